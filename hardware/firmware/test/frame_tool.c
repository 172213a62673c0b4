/* Cross-check tool for tests/test_rig_firmware.py: runs the C protocol core on hex input.
 *
 *   frame_tool crc HEX                 CRC-16 of the bytes, as 4 hex digits
 *   frame_tool decode HEX              feed a byte stream to the receiver; one line per valid frame
 *                                      "<type> <seq> <fields...>", then "stats <frames> <cobs> <length>
 *                                      <crc> <type> <overruns>"
 *   frame_tool encode TYPE SEQ F...    wire bytes of one frame as hex (TYPE: hello|sensor|command|request)
 */
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "rig_protocol.h"

static size_t unhex(const char *s, uint8_t *out, size_t cap) {
    size_t n = 0;
    while (s[0] && s[1] && n < cap) {
        unsigned v;
        if (sscanf(s, "%2x", &v) != 1) break;
        out[n++] = (uint8_t)v;
        s += 2;
    }
    return n;
}

static void print_frame(const rp_frame_t *f) {
    switch (f->type) {
    case RP_TYPE_HELLO:
        printf("hello %u %u %u %u %u %u %u\n", f->seq, f->u.hello.fw_version, f->u.hello.sample_period_us,
               f->u.hello.watchdog_ms, f->u.hello.adc_max, f->u.hello.dac_max, f->u.hello.reset_flags);
        break;
    case RP_TYPE_SENSOR:
        printf("sensor %u %lu %u %u %u %u %u %u %u %u %u %u\n", f->seq, (unsigned long)f->u.sensor.t_us,
               f->u.sensor.lc1, f->u.sensor.lc2, f->u.sensor.pot, f->u.sensor.mon1, f->u.sensor.mon2,
               f->u.sensor.sp1, f->u.sensor.sp2, f->u.sensor.ack, f->u.sensor.flags, f->u.sensor.rx_errors);
        break;
    case RP_TYPE_COMMAND:
        printf("command %u %u %u %u\n", f->seq, f->u.command.sp1, f->u.command.sp2, f->u.command.heartbeat);
        break;
    default:
        printf("request %u\n", f->seq);
        break;
    }
}

static unsigned long arg(char **argv, int i) { return strtoul(argv[i], NULL, 0); }

int main(int argc, char **argv) {
    static uint8_t buf[1 << 20];
    if (argc >= 3 && strcmp(argv[1], "crc") == 0) {
        size_t n = unhex(argv[2], buf, sizeof buf);
        printf("%04x\n", rp_crc16(buf, n));
        return 0;
    }
    if (argc >= 3 && strcmp(argv[1], "decode") == 0) {
        size_t n = unhex(argv[2], buf, sizeof buf), i;
        rp_rx_t rx;
        rp_frame_t f;
        rp_rx_init(&rx);
        for (i = 0; i < n; i++) {
            if (rp_rx_byte(&rx, buf[i], &f)) print_frame(&f);
        }
        printf("stats %lu %lu %lu %lu %lu %lu\n", (unsigned long)rx.stats.frames, (unsigned long)rx.stats.cobs_errors,
               (unsigned long)rx.stats.length_errors, (unsigned long)rx.stats.crc_errors,
               (unsigned long)rx.stats.type_errors, (unsigned long)rx.stats.overruns);
        return 0;
    }
    if (argc >= 4 && strcmp(argv[1], "encode") == 0) {
        rp_frame_t f;
        uint8_t wire[RP_MAX_WIRE];
        size_t n, i;
        memset(&f, 0, sizeof f);
        f.seq = (uint16_t)arg(argv, 3);
        if (strcmp(argv[2], "hello") == 0 && argc == 10) {
            f.type = RP_TYPE_HELLO;
            f.u.hello.fw_version = (uint16_t)arg(argv, 4);
            f.u.hello.sample_period_us = (uint16_t)arg(argv, 5);
            f.u.hello.watchdog_ms = (uint16_t)arg(argv, 6);
            f.u.hello.adc_max = (uint16_t)arg(argv, 7);
            f.u.hello.dac_max = (uint16_t)arg(argv, 8);
            f.u.hello.reset_flags = (uint8_t)arg(argv, 9);
        } else if (strcmp(argv[2], "sensor") == 0 && argc == 15) {
            f.type = RP_TYPE_SENSOR;
            f.u.sensor.t_us = (uint32_t)arg(argv, 4);
            f.u.sensor.lc1 = (uint16_t)arg(argv, 5);
            f.u.sensor.lc2 = (uint16_t)arg(argv, 6);
            f.u.sensor.pot = (uint16_t)arg(argv, 7);
            f.u.sensor.mon1 = (uint16_t)arg(argv, 8);
            f.u.sensor.mon2 = (uint16_t)arg(argv, 9);
            f.u.sensor.sp1 = (uint16_t)arg(argv, 10);
            f.u.sensor.sp2 = (uint16_t)arg(argv, 11);
            f.u.sensor.ack = (uint16_t)arg(argv, 12);
            f.u.sensor.flags = (uint8_t)arg(argv, 13);
            f.u.sensor.rx_errors = (uint8_t)arg(argv, 14);
        } else if (strcmp(argv[2], "command") == 0 && argc == 7) {
            f.type = RP_TYPE_COMMAND;
            f.u.command.sp1 = (uint16_t)arg(argv, 4);
            f.u.command.sp2 = (uint16_t)arg(argv, 5);
            f.u.command.heartbeat = (uint16_t)arg(argv, 6);
        } else if (strcmp(argv[2], "request") == 0 && argc == 4) {
            f.type = RP_TYPE_HELLO_REQUEST;
        } else {
            fprintf(stderr, "frame_tool: encode TYPE SEQ FIELDS...: wrong type or field count\n");
            return 2;
        }
        n = rp_encode_frame(&f, wire);
        for (i = 0; i < n; i++) printf("%02x", wire[i]);
        printf("\n");
        return 0;
    }
    fprintf(stderr, "usage: frame_tool crc HEX | decode HEX | encode TYPE SEQ FIELDS...\n");
    return 2;
}
