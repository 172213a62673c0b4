/* Rig serial protocol core: CRC-16/CCITT-FALSE, COBS, frame pack/unpack, receiver, watchdog.
 *
 * Portable C99 with no hardware access: the Uno sketch (rig_firmware.ino) uses it, and the host
 * unit tests (../test/test_protocol.c) run it with gcc. The byte layout is hardware/PROTOCOL.md; the
 * Python twin is mpajax/rig/protocol.py. A wire frame is COBS(body) + 0x00 with
 * body = type | seq (u16) | payload | crc (u16), little-endian, crc over type, seq and payload.
 */
#ifndef RIG_PROTOCOL_H
#define RIG_PROTOCOL_H

#include <stddef.h>
#include <stdint.h>

#ifdef __cplusplus
extern "C" {
#endif

#define RP_VERSION 1u
#define RP_TYPE_HELLO 0x1u
#define RP_TYPE_SENSOR 0x2u
#define RP_TYPE_COMMAND 0x3u
#define RP_TYPE_HELLO_REQUEST 0x4u

#define RP_WATCHDOG_MS 200u      /* vent after this long without a valid command */
#define RP_SAMPLE_PERIOD_US 10000u /* 100 Hz sensor frames */
#define RP_FW_VERSION 0x0100u

/* Sensor-frame flags */
#define RP_FLAG_VENTED 0x01u  /* set-points forced to 0 by the watchdog since the last command */
#define RP_FLAG_CLAMPED 0x02u /* the last command asked for more than the DAC full scale */
#define RP_FLAG_LATE 0x04u    /* the loop missed a sample slot */
#define RP_FLAG_BOOT 0x08u    /* first sensor frame after reset */

#define RP_HELLO_LEN 11u
#define RP_SENSOR_LEN 22u
#define RP_COMMAND_LEN 6u
#define RP_HELLO_REQUEST_LEN 0u
#define RP_MAX_BODY 64u
#define RP_MAX_CHUNK (RP_MAX_BODY + RP_MAX_BODY / 254u + 2u) /* longest COBS chunk we accept */
#define RP_MAX_WIRE (RP_MAX_CHUNK + 1u)                      /* + delimiter */

typedef struct {
    uint16_t fw_version;
    uint16_t sample_period_us;
    uint16_t watchdog_ms;
    uint16_t adc_max;
    uint16_t dac_max;
    uint8_t reset_flags;
} rp_hello_t;

typedef struct {
    uint32_t t_us;
    uint16_t lc1, lc2, pot, mon1, mon2; /* raw counts */
    uint16_t sp1, sp2;                  /* set-point codes in force */
    uint16_t ack;                       /* heartbeat of the last valid command */
    uint8_t flags;
    uint8_t rx_errors;                  /* bad frames received, saturating */
} rp_sensor_t;

typedef struct {
    uint16_t sp1, sp2, heartbeat;
} rp_command_t;

typedef struct {
    uint8_t type; /* RP_TYPE_* */
    uint16_t seq;
    union {
        rp_hello_t hello;
        rp_sensor_t sensor;
        rp_command_t command;
    } u;
} rp_frame_t;

/* CRC-16/CCITT-FALSE: poly 0x1021, init 0xFFFF, no reflection, xorout 0; "123456789" -> 0x29B1. */
uint16_t rp_crc16(const uint8_t *data, size_t n);

/* COBS. encode: out needs n + n/254 + 1 bytes; returns the encoded length (no delimiter).
 * decode: returns the decoded length, or -1 if the input is not valid COBS or exceeds cap. */
size_t rp_cobs_encode(const uint8_t *in, size_t n, uint8_t *out);
int rp_cobs_decode(const uint8_t *in, size_t n, uint8_t *out, size_t cap);

/* Whole wire frame (COBS + 0x00) of f into wire[RP_MAX_WIRE]; returns its length, 0 for an unknown type. */
size_t rp_encode_frame(const rp_frame_t *f, uint8_t *wire);

/* Result of parsing one chunk (the bytes between two delimiters). */
enum { RP_OK = 0, RP_ERR_COBS, RP_ERR_LENGTH, RP_ERR_CRC, RP_ERR_TYPE };
int rp_parse_chunk(const uint8_t *chunk, size_t n, rp_frame_t *f);

typedef struct {
    uint32_t frames, cobs_errors, length_errors, crc_errors, type_errors, overruns;
} rp_rx_stats_t;

/* Byte-at-a-time receiver that resynchronises at every 0x00 and never fails. */
typedef struct {
    uint8_t buf[RP_MAX_CHUNK];
    uint8_t n;
    uint8_t skipping; /* in an overrun: drop bytes up to the next delimiter */
    rp_rx_stats_t stats;
} rp_rx_t;

void rp_rx_init(rp_rx_t *rx);
/* Feed one byte; returns 1 when *out holds a newly decoded valid frame. */
int rp_rx_byte(rp_rx_t *rx, uint8_t byte, rp_frame_t *out);
uint32_t rp_rx_bad(const rp_rx_t *rx);

/* Command watchdog: vent when no valid command for RP_WATCHDOG_MS (wrap-safe in micros()). */
typedef struct {
    uint32_t last_us;
    uint8_t fed;    /* a command has arrived since boot */
    uint8_t vented; /* set-points are forced to 0 */
} rp_watchdog_t;

void rp_watchdog_init(rp_watchdog_t *wd); /* starts vented: nothing commanded yet */
void rp_watchdog_feed(rp_watchdog_t *wd, uint32_t now_us);
/* Returns 1 exactly once when the watchdog trips (the caller sets both set-points to 0). */
int rp_watchdog_poll(rp_watchdog_t *wd, uint32_t now_us);

#ifdef __cplusplus
}
#endif

#endif /* RIG_PROTOCOL_H */
