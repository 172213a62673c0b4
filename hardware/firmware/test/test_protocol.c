/* Host unit tests of the protocol core: `make -C hardware/firmware test`. Exit status 0 = all passed.
 * The shared vector below is also checked by tests/test_rig_firmware.py against the Python encoder. */
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "rig_protocol.h"

static int failures = 0, checks = 0;

#define CHECK(cond)                                                                 \
    do {                                                                            \
        checks++;                                                                   \
        if (!(cond)) {                                                              \
            failures++;                                                             \
            fprintf(stderr, "%s:%d: check failed: %s\n", __FILE__, __LINE__, #cond); \
        }                                                                           \
    } while (0)

/* Sensor frame seq 0x0102, t_us 0x01020304, lc1..mon2 = 1000, 2000, 2048, 0, 4092, sp 0 and 1023,
 * ack 0x0300, flags 0x05, rx_errors 7 (same as SHARED_VECTOR in tests/test_rig_firmware.py). */
static const char SHARED_VECTOR_HEX[] = "0c12020104030201e803d00702080103fc0f0103ff03060305075bb400";

static void test_crc(void) {
    const uint8_t msg[] = "123456789";
    CHECK(rp_crc16(msg, 9) == 0x29B1u);
    CHECK(rp_crc16(msg, 0) == 0xFFFFu);
}

static void roundtrip_cobs(const uint8_t *in, size_t n) {
    uint8_t enc[600], dec[600];
    size_t m = rp_cobs_encode(in, n, enc), i;
    int k;
    CHECK(m <= n + n / 254 + 1);
    for (i = 0; i < m; i++) CHECK(enc[i] != 0);
    k = rp_cobs_decode(enc, m, dec, sizeof dec);
    CHECK(k == (int)n);
    CHECK(k < 0 || memcmp(in, dec, n) == 0);
}

static void test_cobs(void) {
    uint8_t buf[600];
    size_t i, n;
    const uint8_t known_in[] = {0x11, 0x22, 0x00, 0x33};
    const uint8_t known_out[] = {0x03, 0x11, 0x22, 0x02, 0x33};
    uint8_t out[8];
    CHECK(rp_cobs_encode(known_in, 4, out) == 5 && memcmp(out, known_out, 5) == 0);
    roundtrip_cobs(buf, 0);
    memset(buf, 0, sizeof buf);
    roundtrip_cobs(buf, 1);
    roundtrip_cobs(buf, 300);
    for (i = 0; i < sizeof buf; i++) buf[i] = (uint8_t)(1 + i % 255);
    roundtrip_cobs(buf, 253);
    roundtrip_cobs(buf, 254);
    roundtrip_cobs(buf, 255);
    roundtrip_cobs(buf, 520);
    srand(1);
    for (n = 0; n < 2000; n++) {
        size_t len = (size_t)(rand() % 120);
        for (i = 0; i < len; i++) buf[i] = (uint8_t)((rand() % 4 == 0) ? 0 : rand());
        roundtrip_cobs(buf, len);
    }
    /* invalid: block runs past the end, embedded zero */
    {
        const uint8_t bad1[] = {0x05, 0x11, 0x22};
        const uint8_t bad2[] = {0x03, 0x11, 0x00};
        CHECK(rp_cobs_decode(bad1, 3, out, sizeof out) == -1);
        CHECK(rp_cobs_decode(bad2, 3, out, sizeof out) == -1);
    }
}

static rp_frame_t sample_sensor(void) {
    rp_frame_t f;
    memset(&f, 0, sizeof f);
    f.type = RP_TYPE_SENSOR;
    f.seq = 0x0102;
    f.u.sensor.t_us = 0x01020304ul;
    f.u.sensor.lc1 = 1000;
    f.u.sensor.lc2 = 2000;
    f.u.sensor.pot = 2048;
    f.u.sensor.mon1 = 0;
    f.u.sensor.mon2 = 4092;
    f.u.sensor.sp1 = 0;
    f.u.sensor.sp2 = 1023;
    f.u.sensor.ack = 0x0300;
    f.u.sensor.flags = 0x05;
    f.u.sensor.rx_errors = 7;
    return f;
}

/* field by field: struct padding is not compared */
static int hello_eq(const rp_hello_t *a, const rp_hello_t *b) {
    return a->fw_version == b->fw_version && a->sample_period_us == b->sample_period_us &&
           a->watchdog_ms == b->watchdog_ms && a->adc_max == b->adc_max && a->dac_max == b->dac_max &&
           a->reset_flags == b->reset_flags;
}

static int sensor_eq(const rp_sensor_t *a, const rp_sensor_t *b) {
    return a->t_us == b->t_us && a->lc1 == b->lc1 && a->lc2 == b->lc2 && a->pot == b->pot && a->mon1 == b->mon1 &&
           a->mon2 == b->mon2 && a->sp1 == b->sp1 && a->sp2 == b->sp2 && a->ack == b->ack && a->flags == b->flags &&
           a->rx_errors == b->rx_errors;
}

static int feed(rp_rx_t *rx, const uint8_t *data, size_t n, rp_frame_t *frames, int max) {
    int got = 0;
    size_t i;
    rp_frame_t f;
    for (i = 0; i < n; i++) {
        if (rp_rx_byte(rx, data[i], &f) && got < max) frames[got++] = f;
    }
    return got;
}

static void test_frames(void) {
    uint8_t wire[RP_MAX_WIRE];
    rp_frame_t f = sample_sensor(), g[4];
    rp_rx_t rx;
    size_t n = rp_encode_frame(&f, wire), i;
    CHECK(n == 1 + 3 + RP_SENSOR_LEN + 2 + 1);
    CHECK(wire[n - 1] == 0);
    for (i = 0; i + 1 < n; i++) CHECK(wire[i] != 0);
    rp_rx_init(&rx);
    CHECK(feed(&rx, wire, n, g, 4) == 1);
    CHECK(sensor_eq(&g[0].u.sensor, &f.u.sensor) && g[0].seq == f.seq);

    /* every type round-trips */
    {
        rp_frame_t h, c, q;
        memset(&h, 0, sizeof h);
        h.type = RP_TYPE_HELLO;
        h.seq = 7;
        h.u.hello.fw_version = RP_FW_VERSION;
        h.u.hello.sample_period_us = RP_SAMPLE_PERIOD_US;
        h.u.hello.watchdog_ms = RP_WATCHDOG_MS;
        h.u.hello.adc_max = 4092;
        h.u.hello.dac_max = 1023;
        h.u.hello.reset_flags = 2;
        memset(&c, 0, sizeof c);
        c.type = RP_TYPE_COMMAND;
        c.seq = 0xFFFF;
        c.u.command.sp1 = 511;
        c.u.command.sp2 = 0;
        c.u.command.heartbeat = 0xABCD;
        memset(&q, 0, sizeof q);
        q.type = RP_TYPE_HELLO_REQUEST;
        n = rp_encode_frame(&h, wire);
        CHECK(feed(&rx, wire, n, g, 4) == 1 && g[0].type == RP_TYPE_HELLO && hello_eq(&g[0].u.hello, &h.u.hello));
        n = rp_encode_frame(&c, wire);
        CHECK(feed(&rx, wire, n, g, 4) == 1 && g[0].type == RP_TYPE_COMMAND && g[0].seq == 0xFFFF &&
              g[0].u.command.sp1 == 511 && g[0].u.command.heartbeat == 0xABCD);
        n = rp_encode_frame(&q, wire);
        CHECK(feed(&rx, wire, n, g, 4) == 1 && g[0].type == RP_TYPE_HELLO_REQUEST);
        c.type = 0x9; /* unknown type */
        CHECK(rp_encode_frame(&c, wire) == 0);
    }
}

static void test_resync(void) {
    uint8_t wire[RP_MAX_WIRE], stream[4096];
    rp_frame_t f = sample_sensor(), g[128];
    rp_rx_t rx;
    size_t n = rp_encode_frame(&f, wire), len = 0, i;
    int k, got;

    /* garbage (no zero) + delimiter, truncated copy + delimiter, bad CRC, good frame */
    rp_rx_init(&rx);
    for (i = 0; i < 30; i++) stream[len++] = (uint8_t)(1 + (i * 37) % 255);
    stream[len++] = 0;
    memcpy(stream + len, wire, 10);
    len += 10;
    stream[len++] = 0;
    memcpy(stream + len, wire, n);
    stream[len + 5] ^= 0x40; /* flip a bit inside the body: CRC (or COBS) error */
    if (stream[len + 5] == 0) stream[len + 5] = 0x41;
    len += n;
    memcpy(stream + len, wire, n);
    len += n;
    got = feed(&rx, stream, len, g, 128);
    CHECK(got == 1);
    CHECK(rp_rx_bad(&rx) == 3);
    CHECK(rx.stats.frames == 1);

    /* an endless run without delimiters is an overrun, then the next frame decodes */
    rp_rx_init(&rx);
    len = 0;
    for (i = 0; i < 500; i++) stream[len++] = 0x55;
    memcpy(stream + len, wire, n); /* its first bytes end the overrun at its delimiter... */
    len += n;
    memcpy(stream + len, wire, n); /* ...so this one decodes */
    len += n;
    got = feed(&rx, stream, len, g, 128);
    CHECK(got == 1);
    CHECK(rx.stats.overruns == 1);

    /* random garbage with zeros between good frames: every good frame survives (property-style) */
    srand(7);
    for (k = 0; k < 200; k++) {
        int frames = 0;
        rp_rx_init(&rx);
        len = 0;
        while (len + 2 * RP_MAX_WIRE + 60 < sizeof stream) {
            size_t gl = (size_t)(rand() % 50);
            for (i = 0; i < gl; i++) stream[len++] = (uint8_t)rand();
            stream[len++] = 0;
            memcpy(stream + len, wire, n);
            len += n;
            frames++;
        }
        got = feed(&rx, stream, len, g, 128);
        CHECK(got >= frames); /* random garbage could (rarely) contain a valid frame, never fewer */
    }
}

static void test_watchdog(void) {
    rp_watchdog_t wd;
    uint32_t t0 = 0xFFFFFFFFul - 50000ul; /* 50 ms before micros() wraps */
    rp_watchdog_init(&wd);
    CHECK(wd.vented == 1);
    CHECK(rp_watchdog_poll(&wd, 0) == 0); /* nothing commanded yet: already vented, no trip */
    rp_watchdog_feed(&wd, t0);
    CHECK(wd.vented == 0);
    CHECK(rp_watchdog_poll(&wd, t0 + 199999ul) == 0); /* crosses the wrap */
    CHECK(rp_watchdog_poll(&wd, t0 + 200000ul) == 1);
    CHECK(wd.vented == 1);
    CHECK(rp_watchdog_poll(&wd, t0 + 300000ul) == 0); /* trips once */
    rp_watchdog_feed(&wd, t0 + 300000ul);
    CHECK(rp_watchdog_poll(&wd, t0 + 400000ul) == 0);
    CHECK(rp_watchdog_poll(&wd, t0 + 500000ul) == 1);
}

int main(void) {
    uint8_t wire[RP_MAX_WIRE];
    rp_frame_t f = sample_sensor();
    size_t n = rp_encode_frame(&f, wire), i;
    char hex[2 * RP_MAX_WIRE + 1];
    for (i = 0; i < n; i++) sprintf(hex + 2 * i, "%02x", wire[i]);
    CHECK(strcmp(hex, SHARED_VECTOR_HEX) == 0);
    test_crc();
    test_cobs();
    test_frames();
    test_resync();
    test_watchdog();
    printf("shared sensor vector: %s\n%d checks, %d failures\n", hex, checks, failures);
    return failures ? 1 : 0;
}
