// Pendulum rig firmware for the Arduino Uno (ATmega328P, 16 MHz): paper Sec. 4.1, hardware/WIRING.md.
//
// Every 10 ms: read the two load cells, the potentiometer and the two ITV1050 monitor outputs (each the
// sum of 4 ADC conversions, 0..4092) and send one sensor frame. Receive command frames with the two
// regulator set-points (10-bit codes) and apply them on Timer1 PWM (D9, D10; a 2nd-order RC filter and
// a buffer make the 0-5 V signal). No valid command for 200 ms -> both set-points 0 (vent). The
// protocol itself (COBS, CRC, frames, watchdog) is rig_protocol.c, unit-tested on the host.
//
// Build: make -C hardware/firmware avr (arduino-mk), or open this folder in the Arduino IDE.

#include <avr/wdt.h>

#include "rig_protocol.h"

static const uint8_t PIN_LC1 = A0, PIN_LC2 = A1, PIN_POT = A2, PIN_MON1 = A3, PIN_MON2 = A4;
static const uint8_t PIN_SP1 = 9, PIN_SP2 = 10;  // OC1A, OC1B
static const uint16_t DAC_MAX = 1023;             // 10-bit phase-correct PWM, TOP = 0x3FF
static const uint16_t ADC_MAX = 4 * 1023;
static const uint32_t BAUD = 115200;

static rp_rx_t rx;
static rp_watchdog_t cmd_wd;
static uint16_t sp[2];
static uint16_t tx_seq, ack;
static uint8_t flags = RP_FLAG_BOOT | RP_FLAG_VENTED;
static uint8_t reset_flags;
static uint32_t next_sample;

static void set_points(uint16_t a, uint16_t b) {
  sp[0] = a > DAC_MAX ? DAC_MAX : a;
  sp[1] = b > DAC_MAX ? DAC_MAX : b;
  OCR1A = sp[0];  // phase-correct mode: 0 is a constant low, DAC_MAX a constant high
  OCR1B = sp[1];
}

static void pwm_init() {
  // Timer1 mode 3: phase-correct PWM, 10 bit, no prescaler -> 7.8 kHz; non-inverting on OC1A/OC1B.
  OCR1A = 0;
  OCR1B = 0;
  TCCR1A = _BV(COM1A1) | _BV(COM1B1) | _BV(WGM11) | _BV(WGM10);
  TCCR1B = _BV(CS10);
  pinMode(PIN_SP1, OUTPUT);
  pinMode(PIN_SP2, OUTPUT);
}

static void send(rp_frame_t *f) {
  uint8_t wire[RP_MAX_WIRE];
  f->seq = tx_seq++;
  size_t n = rp_encode_frame(f, wire);
  Serial.write(wire, n);
}

static void send_hello() {
  rp_frame_t f;
  f.type = RP_TYPE_HELLO;
  f.u.hello.fw_version = RP_FW_VERSION;
  f.u.hello.sample_period_us = RP_SAMPLE_PERIOD_US;
  f.u.hello.watchdog_ms = RP_WATCHDOG_MS;
  f.u.hello.adc_max = ADC_MAX;
  f.u.hello.dac_max = DAC_MAX;
  f.u.hello.reset_flags = reset_flags;
  send(&f);
}

static uint16_t read_sum(uint8_t pin) {
  uint16_t s = 0;
  for (uint8_t i = 0; i < 4; i++) s += analogRead(pin);
  return s;
}

static void send_sensor(uint32_t t_us) {
  rp_frame_t f;
  f.type = RP_TYPE_SENSOR;
  f.u.sensor.t_us = t_us;
  f.u.sensor.lc1 = read_sum(PIN_LC1);
  f.u.sensor.lc2 = read_sum(PIN_LC2);
  f.u.sensor.pot = read_sum(PIN_POT);
  f.u.sensor.mon1 = read_sum(PIN_MON1);
  f.u.sensor.mon2 = read_sum(PIN_MON2);
  f.u.sensor.sp1 = sp[0];
  f.u.sensor.sp2 = sp[1];
  f.u.sensor.ack = ack;
  f.u.sensor.flags = flags;
  uint32_t bad = rp_rx_bad(&rx);
  f.u.sensor.rx_errors = bad > 255 ? 255 : (uint8_t)bad;
  send(&f);
  flags &= (uint8_t)~(RP_FLAG_BOOT | RP_FLAG_LATE);
}

void setup() {
  reset_flags = MCUSR;
  MCUSR = 0;
  wdt_disable();
  pwm_init();  // first: the regulators see 0 V as soon as the pins drive (100k pull-downs before that)
  set_points(0, 0);
  Serial.begin(BAUD);
  rp_rx_init(&rx);
  rp_watchdog_init(&cmd_wd);
  wdt_enable(WDTO_250MS);  // a hung loop resets the MCU: pins float, pull-downs give 0 V
  send_hello();
  next_sample = micros();
}

void loop() {
  wdt_reset();
  while (Serial.available() > 0) {
    rp_frame_t f;
    if (!rp_rx_byte(&rx, (uint8_t)Serial.read(), &f)) continue;
    if (f.type == RP_TYPE_COMMAND) {
      uint8_t clamped = f.u.command.sp1 > DAC_MAX || f.u.command.sp2 > DAC_MAX;
      set_points(f.u.command.sp1, f.u.command.sp2);
      ack = f.u.command.heartbeat;
      rp_watchdog_feed(&cmd_wd, micros());
      flags = (uint8_t)((flags & ~(RP_FLAG_VENTED | RP_FLAG_CLAMPED)) | (clamped ? RP_FLAG_CLAMPED : 0));
    } else if (f.type == RP_TYPE_HELLO_REQUEST) {
      send_hello();
    }
  }
  uint32_t now = micros();
  if (rp_watchdog_poll(&cmd_wd, now)) {
    set_points(0, 0);
    flags |= RP_FLAG_VENTED;
  }
  if ((int32_t)(now - next_sample) >= 0) {
    next_sample += RP_SAMPLE_PERIOD_US;
    if ((int32_t)(now - next_sample) >= 0) {  // fell a whole period behind: resync, say so
      flags |= RP_FLAG_LATE;
      next_sample = now + RP_SAMPLE_PERIOD_US;
    }
    send_sensor(now);
  }
}
