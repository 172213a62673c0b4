/* Rig serial protocol core (see rig_protocol.h and hardware/PROTOCOL.md). */
#include "rig_protocol.h"

#include <string.h>

uint16_t rp_crc16(const uint8_t *data, size_t n) {
    uint16_t crc = 0xFFFFu;
    size_t i;
    uint8_t bit;
    for (i = 0; i < n; i++) {
        crc ^= (uint16_t)((uint16_t)data[i] << 8);
        for (bit = 0; bit < 8; bit++) {
            crc = (crc & 0x8000u) ? (uint16_t)((crc << 1) ^ 0x1021u) : (uint16_t)(crc << 1);
        }
    }
    return crc;
}

size_t rp_cobs_encode(const uint8_t *in, size_t n, uint8_t *out) {
    size_t code_at = 0, o = 1, i;
    uint8_t code = 1;
    for (i = 0; i < n; i++) {
        if (in[i] == 0) {
            out[code_at] = code;
            code_at = o++;
            code = 1;
        } else {
            out[o++] = in[i];
            if (++code == 0xFF) {
                out[code_at] = code;
                code_at = o++;
                code = 1;
            }
        }
    }
    out[code_at] = code;
    return o;
}

int rp_cobs_decode(const uint8_t *in, size_t n, uint8_t *out, size_t cap) {
    size_t i = 0, o = 0, k;
    while (i < n) {
        uint8_t code = in[i++];
        if (code == 0 || (size_t)(code - 1) > n - i) {
            return -1; /* a zero inside a chunk, or a block running past the end */
        }
        for (k = 1; k < code; k++) {
            if (in[i] == 0 || o >= cap) {
                return -1;
            }
            out[o++] = in[i++];
        }
        if (code < 0xFF && i < n) {
            if (o >= cap) {
                return -1;
            }
            out[o++] = 0;
        }
    }
    return (int)o;
}

static void put16(uint8_t *p, uint16_t v) {
    p[0] = (uint8_t)(v & 0xFFu);
    p[1] = (uint8_t)(v >> 8);
}

static void put32(uint8_t *p, uint32_t v) {
    put16(p, (uint16_t)(v & 0xFFFFu));
    put16(p + 2, (uint16_t)(v >> 16));
}

static uint16_t get16(const uint8_t *p) { return (uint16_t)(p[0] | ((uint16_t)p[1] << 8)); }

static uint32_t get32(const uint8_t *p) { return (uint32_t)get16(p) | ((uint32_t)get16(p + 2) << 16); }

static int payload_len(uint8_t type) {
    switch (type) {
    case RP_TYPE_HELLO: return RP_HELLO_LEN;
    case RP_TYPE_SENSOR: return RP_SENSOR_LEN;
    case RP_TYPE_COMMAND: return RP_COMMAND_LEN;
    case RP_TYPE_HELLO_REQUEST: return RP_HELLO_REQUEST_LEN;
    default: return -1;
    }
}

size_t rp_encode_frame(const rp_frame_t *f, uint8_t *wire) {
    uint8_t body[RP_MAX_BODY];
    uint8_t *p = body + 3;
    size_t n;
    uint16_t crc;
    if (payload_len(f->type) < 0) {
        return 0;
    }
    body[0] = (uint8_t)((RP_VERSION << 4) | f->type);
    put16(body + 1, f->seq);
    switch (f->type) {
    case RP_TYPE_HELLO:
        put16(p, f->u.hello.fw_version);
        put16(p + 2, f->u.hello.sample_period_us);
        put16(p + 4, f->u.hello.watchdog_ms);
        put16(p + 6, f->u.hello.adc_max);
        put16(p + 8, f->u.hello.dac_max);
        p[10] = f->u.hello.reset_flags;
        break;
    case RP_TYPE_SENSOR:
        put32(p, f->u.sensor.t_us);
        put16(p + 4, f->u.sensor.lc1);
        put16(p + 6, f->u.sensor.lc2);
        put16(p + 8, f->u.sensor.pot);
        put16(p + 10, f->u.sensor.mon1);
        put16(p + 12, f->u.sensor.mon2);
        put16(p + 14, f->u.sensor.sp1);
        put16(p + 16, f->u.sensor.sp2);
        put16(p + 18, f->u.sensor.ack);
        p[20] = f->u.sensor.flags;
        p[21] = f->u.sensor.rx_errors;
        break;
    case RP_TYPE_COMMAND:
        put16(p, f->u.command.sp1);
        put16(p + 2, f->u.command.sp2);
        put16(p + 4, f->u.command.heartbeat);
        break;
    default: /* RP_TYPE_HELLO_REQUEST: no payload */
        break;
    }
    n = 3u + (size_t)payload_len(f->type);
    crc = rp_crc16(body, n);
    put16(body + n, crc);
    n = rp_cobs_encode(body, n + 2u, wire);
    wire[n] = 0;
    return n + 1u;
}

/* Same order of checks as mpajax/rig/protocol.py, so both count the same causes. */
int rp_parse_chunk(const uint8_t *chunk, size_t n, rp_frame_t *f) {
    uint8_t body[RP_MAX_CHUNK];
    const uint8_t *p = body + 3;
    int len = rp_cobs_decode(chunk, n, body, sizeof body);
    uint8_t type;
    if (len < 0) {
        return RP_ERR_COBS;
    }
    if (len < 5) {
        return RP_ERR_LENGTH;
    }
    if (rp_crc16(body, (size_t)len - 2u) != get16(body + len - 2)) {
        return RP_ERR_CRC;
    }
    type = body[0] & 0x0Fu;
    if ((body[0] >> 4) != RP_VERSION || payload_len(type) < 0) {
        return RP_ERR_TYPE;
    }
    if (len - 5 != payload_len(type)) {
        return RP_ERR_LENGTH;
    }
    f->type = type;
    f->seq = get16(body + 1);
    switch (type) {
    case RP_TYPE_HELLO:
        f->u.hello.fw_version = get16(p);
        f->u.hello.sample_period_us = get16(p + 2);
        f->u.hello.watchdog_ms = get16(p + 4);
        f->u.hello.adc_max = get16(p + 6);
        f->u.hello.dac_max = get16(p + 8);
        f->u.hello.reset_flags = p[10];
        break;
    case RP_TYPE_SENSOR:
        f->u.sensor.t_us = get32(p);
        f->u.sensor.lc1 = get16(p + 4);
        f->u.sensor.lc2 = get16(p + 6);
        f->u.sensor.pot = get16(p + 8);
        f->u.sensor.mon1 = get16(p + 10);
        f->u.sensor.mon2 = get16(p + 12);
        f->u.sensor.sp1 = get16(p + 14);
        f->u.sensor.sp2 = get16(p + 16);
        f->u.sensor.ack = get16(p + 18);
        f->u.sensor.flags = p[20];
        f->u.sensor.rx_errors = p[21];
        break;
    case RP_TYPE_COMMAND:
        f->u.command.sp1 = get16(p);
        f->u.command.sp2 = get16(p + 2);
        f->u.command.heartbeat = get16(p + 4);
        break;
    default:
        break;
    }
    return RP_OK;
}

void rp_rx_init(rp_rx_t *rx) { memset(rx, 0, sizeof *rx); }

int rp_rx_byte(rp_rx_t *rx, uint8_t byte, rp_frame_t *out) {
    int r;
    if (byte != 0) {
        if (rx->skipping) {
            return 0;
        }
        if (rx->n >= RP_MAX_CHUNK) {
            rx->stats.overruns++;
            rx->n = 0;
            rx->skipping = 1;
            return 0;
        }
        rx->buf[rx->n++] = byte;
        return 0;
    }
    if (rx->skipping) {
        rx->skipping = 0;
        return 0;
    }
    if (rx->n == 0) {
        return 0; /* empty chunk: back-to-back delimiters are allowed */
    }
    r = rp_parse_chunk(rx->buf, rx->n, out);
    rx->n = 0;
    switch (r) {
    case RP_OK: rx->stats.frames++; return 1;
    case RP_ERR_COBS: rx->stats.cobs_errors++; break;
    case RP_ERR_LENGTH: rx->stats.length_errors++; break;
    case RP_ERR_CRC: rx->stats.crc_errors++; break;
    default: rx->stats.type_errors++; break;
    }
    return 0;
}

uint32_t rp_rx_bad(const rp_rx_t *rx) {
    const rp_rx_stats_t *s = &rx->stats;
    return s->cobs_errors + s->length_errors + s->crc_errors + s->type_errors + s->overruns;
}

void rp_watchdog_init(rp_watchdog_t *wd) {
    wd->last_us = 0;
    wd->fed = 0;
    wd->vented = 1;
}

void rp_watchdog_feed(rp_watchdog_t *wd, uint32_t now_us) {
    wd->last_us = now_us;
    wd->fed = 1;
    wd->vented = 0;
}

int rp_watchdog_poll(rp_watchdog_t *wd, uint32_t now_us) {
    /* Unsigned difference: correct across the 2^32 us wrap of micros(). */
    if (wd->fed && !wd->vented && (uint32_t)(now_us - wd->last_us) >= RP_WATCHDOG_MS * 1000ul) {
        wd->vented = 1;
        return 1;
    }
    return 0;
}
