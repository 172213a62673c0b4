/* Firmware-in-the-loop harness: runs the real rig firmware ELF on simavr's ATmega328P.
 *
 *   rig_sim [--adc MV0,MV1,MV2,MV3,MV4] [--ms N] [--linger MS] [--hang-at MS] [--realtime] [--timer1]
 *           rig_firmware.elf
 *
 * UART0 is bridged to stdin/stdout as raw bytes, so anything that speaks hardware/PROTOCOL.md over a byte
 * stream (tests/test_rig_firmware_sim.py with mpajax.rig.protocol) can talk to the unmodified binary. A0..A4
 * are held at fixed millivolts (AVcc = AREF = 5 V). The run ends after N ms of simulated time, or at EOF on
 * stdin once every byte read has been handed to the UART (plus --linger MS of simulated time). Simulated
 * time is decoupled from the wall clock: the firmware's micros() follows CPU cycles, so timing assertions
 * hold however fast or slow the host is. A summary goes to stderr at the end.
 *
 * --realtime holds simulated time back to the wall clock (it never runs ahead), so that a program with
 * wall-clock timeouts, such as `mpajax rig` on a pseudo-terminal given to the harness as stdin/stdout, sees the
 * firmware at its real pace.
 *
 * --timer1 writes, every 100 ms of simulated time, the registers that make the set-point PWM on D9 (OC1A) and
 * D10 (OC1B) as the firmware left them: "rig_sim: timer1 <ms>: TCCR1A <hex> TCCR1B <hex> DDRB <hex> OCR1A <n>
 * OCR1B <n>". simavr 1.6 does not drive the OC1x pins in phase-correct PWM (no pin edges were seen), so the
 * waveform follows from these registers and the datasheet, not from the pins.
 *
 * --hang-at MS models a firmware hang: at MS ms of simulated time the CPU is sent into a jump-to-self placed
 * past the end of the program (interrupts stay as they were, so the ISRs still run but loop() and its
 * wdt_reset() never do). Only the AVR hardware watchdog gets it out; the harness reports on stderr when the
 * hang began and when the CPU passed the reset vector.
 */
#include <errno.h>
#include <poll.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>
#include <unistd.h>

#include <avr_adc.h>
#include <avr_uart.h>
#include <sim_avr.h>
#include <sim_elf.h>
#include <sim_time.h>

#define F_CPU 16000000u
#define N_ADC 5
/* Host I/O (stdin poll, stdout flush) every 0.5 ms of simulated time: well under one 10 ms sample and one
 * 200 ms watchdog period, and rare enough that the syscalls cost little next to the simulation. */
#define IO_PERIOD_US 500u

static int out_fd = -1;               /* the real stdout; fd 1 is pointed at stderr, see main() */
static uint8_t out_buf[4096];
static size_t out_n;
static uint8_t in_buf[4096];
static size_t in_head, in_len;
static int in_eof;
static int uart_ready;                /* simavr's XON seen and no XOFF since: the RX fifo has room */
static avr_irq_t *uart_in;
static unsigned long bytes_in, bytes_out;

static void flush_out(void) {
    size_t done = 0;
    while (done < out_n) {
        ssize_t k = write(out_fd, out_buf + done, out_n - done);
        if (k < 0 && errno == EINTR) continue;
        if (k < 0) exit(0); /* reader went away: nothing left to talk to */
        done += (size_t)k;
    }
    out_n = 0;
}

static void uart_out_hook(avr_irq_t *irq, uint32_t value, void *param) {
    (void)irq, (void)param;
    if (out_n == sizeof out_buf) flush_out();
    out_buf[out_n++] = (uint8_t)value;
    bytes_out++;
}

/* simavr drops a byte raised into a full RX fifo (or before the firmware enables the receiver), so bytes go
 * in only between XON and XOFF. XOFF can fire from inside avr_raise_irq, which ends the loop at once. */
static void feed_uart(void) {
    while (uart_ready && in_head < in_len) {
        bytes_in++;
        avr_raise_irq(uart_in, in_buf[in_head++]);
    }
}

static void uart_xon_hook(avr_irq_t *irq, uint32_t value, void *param) {
    (void)irq, (void)value, (void)param;
    uart_ready = 1;
    feed_uart();
}

static void uart_xoff_hook(avr_irq_t *irq, uint32_t value, void *param) {
    (void)irq, (void)param;
    if (value) uart_ready = 0;
}

static void poll_stdin(void) {
    if (in_eof || in_head < in_len) return;
    struct pollfd p = {.fd = 0, .events = POLLIN};
    if (poll(&p, 1, 0) <= 0) return;
    ssize_t k = read(0, in_buf, sizeof in_buf);
    if (k < 0 && errno == EINTR) return;
    if (k <= 0) {
        in_eof = 1;
        return;
    }
    in_head = 0;
    in_len = (size_t)k;
}

static void usage(void) {
    fprintf(stderr, "usage: rig_sim [--adc MV0,MV1,MV2,MV3,MV4] [--ms N] [--linger MS] [--hang-at MS] "
                    "[--realtime] [--timer1] rig_firmware.elf\n");
    exit(2);
}

int main(int argc, char **argv) {
    unsigned mv[N_ADC] = {0};
    double run_ms = -1, linger_ms = 0, hang_ms = -1;
    const char *elf = NULL;
    int realtime = 0, timer1 = 0;
    for (int i = 1; i < argc; i++) {
        if (!strcmp(argv[i], "--adc") && i + 1 < argc) {
            char *s = argv[++i];
            for (int c = 0; c < N_ADC; c++) {
                char *end;
                unsigned long v = strtoul(s, &end, 10);
                if (end == s || v > 5000 || (c < N_ADC - 1 ? *end != ',' : *end != 0)) usage();
                mv[c] = (unsigned)v;
                s = end + 1;
            }
        } else if (!strcmp(argv[i], "--ms") && i + 1 < argc) {
            run_ms = atof(argv[++i]);
        } else if (!strcmp(argv[i], "--linger") && i + 1 < argc) {
            linger_ms = atof(argv[++i]);
        } else if (!strcmp(argv[i], "--timer1")) {
            timer1 = 1;
        } else if (!strcmp(argv[i], "--realtime")) {
            realtime = 1;
        } else if (!strcmp(argv[i], "--hang-at") && i + 1 < argc) {
            hang_ms = atof(argv[++i]);
        } else if (argv[i][0] != '-' && !elf) {
            elf = argv[i];
        } else {
            usage();
        }
    }
    if (!elf) usage();

    /* libsimavr printf()s its own chatter (firmware loading, "UART-0 configured ...") to stdout, which is
     * our binary channel: keep the real stdout for UART bytes only and send everything else to stderr. */
    out_fd = dup(1);
    if (out_fd < 0 || dup2(2, 1) < 0) return perror("dup"), 1;
    setvbuf(stdout, NULL, _IOLBF, 0);

    elf_firmware_t fw;
    memset(&fw, 0, sizeof fw);
    if (elf_read_firmware(elf, &fw) != 0) return fprintf(stderr, "rig_sim: cannot read %s\n", elf), 1;
    /* An Arduino-built ELF carries no .mmcu section, so the part, clock and supplies are set here. */
    avr_t *avr = avr_make_mcu_by_name("atmega328p");
    if (!avr) return fprintf(stderr, "rig_sim: libsimavr lacks atmega328p\n"), 1;
    avr_init(avr);
    avr_load_firmware(avr, &fw);
    avr->frequency = F_CPU;
    avr->vcc = avr->avcc = avr->aref = 5000; /* analogRead() uses AVcc as the reference */

    /* STDIO would print the binary stream as text lines; POLL_SLEEP usleep()s on each idle status poll,
     * which would make the Arduino core's busy loop run many times slower than real time. */
    uint32_t flags = 0;
    avr_ioctl(avr, AVR_IOCTL_UART_GET_FLAGS('0'), &flags);
    flags &= ~(uint32_t)(AVR_UART_FLAG_STDIO | AVR_UART_FLAG_POLL_SLEEP);
    avr_ioctl(avr, AVR_IOCTL_UART_SET_FLAGS('0'), &flags);
    uart_in = avr_io_getirq(avr, AVR_IOCTL_UART_GETIRQ('0'), UART_IRQ_INPUT);
    avr_irq_register_notify(avr_io_getirq(avr, AVR_IOCTL_UART_GETIRQ('0'), UART_IRQ_OUTPUT), uart_out_hook, NULL);
    avr_irq_register_notify(avr_io_getirq(avr, AVR_IOCTL_UART_GETIRQ('0'), UART_IRQ_OUT_XON), uart_xon_hook, NULL);
    avr_irq_register_notify(avr_io_getirq(avr, AVR_IOCTL_UART_GETIRQ('0'), UART_IRQ_OUT_XOFF), uart_xoff_hook,
                            NULL);
    for (int c = 0; c < N_ADC; c++) avr_raise_irq(avr_io_getirq(avr, AVR_IOCTL_ADC_GETIRQ, ADC_IRQ_ADC0 + c), mv[c]);

    const avr_cycle_count_t io_cycles = (avr_cycle_count_t)F_CPU / 1000000u * IO_PERIOD_US;
    avr_cycle_count_t end = run_ms >= 0 ? (avr_cycle_count_t)(run_ms * (F_CPU / 1000u)) : (avr_cycle_count_t)-1;
    avr_cycle_count_t next_io = 0;
    /* The hang's jump-to-self: the last word of flash (the bootloader's place on an Uno; this build has none). */
    const avr_flashaddr_t hang_pc = (avr->flashend - 1) & ~(avr_flashaddr_t)1;
    if (hang_ms >= 0 && fw.flashsize > hang_pc) return fprintf(stderr, "rig_sim: no room for --hang-at\n"), 1;
    avr_cycle_count_t hang_at = hang_ms >= 0 ? (avr_cycle_count_t)(hang_ms * (F_CPU / 1000u)) : (avr_cycle_count_t)-1;
    int hung = 0;
    const avr_cycle_count_t report_cycles = F_CPU / 10u; /* --timer1: every 100 ms */
    avr_cycle_count_t next_report = report_cycles;
    struct timespec t0;
    clock_gettime(CLOCK_MONOTONIC, &t0);
    int state = cpu_Running, ended_at_eof = 0;
    while (avr->cycle < end) {
        state = avr_run(avr);
        if (state == cpu_Done || state == cpu_Crashed) break;
        if (timer1 && avr->cycle >= next_report) {
            next_report += report_cycles;
            const uint8_t *d = avr->data; /* ATmega328P data-space addresses */
            fprintf(stderr, "rig_sim: timer1 %.1f: TCCR1A 0x%02x TCCR1B 0x%02x DDRB 0x%02x OCR1A %u OCR1B %u\n",
                    avr->cycle / (F_CPU / 1000.0), d[0x80], d[0x81], d[0x24], d[0x88] | d[0x89] << 8,
                    d[0x8a] | d[0x8b] << 8);
        }
        if (!hung && avr->cycle >= hang_at) {
            hung = 1;
            avr->flash[hang_pc] = 0xff, avr->flash[hang_pc + 1] = 0xcf; /* rjmp .-2 */
            avr->pc = hang_pc;
            fprintf(stderr, "rig_sim: hang at %.3f ms\n", avr->cycle / (F_CPU / 1000.0));
        } else if (hung == 1 && avr->pc == 0) {
            hung = 2;
            fprintf(stderr, "rig_sim: reset at %.3f ms\n", avr->cycle / (F_CPU / 1000.0));
        }
        if (avr->cycle < next_io) continue;
        next_io = avr->cycle + io_cycles;
        flush_out();
        if (realtime) {
            struct timespec now;
            clock_gettime(CLOCK_MONOTONIC, &now);
            double wall_us = (now.tv_sec - t0.tv_sec) * 1e6 + (now.tv_nsec - t0.tv_nsec) / 1e3;
            double ahead_us = avr->cycle / (F_CPU / 1e6) - wall_us;
            if (ahead_us > 0) usleep((useconds_t)ahead_us);
        }
        poll_stdin();
        feed_uart();
        if (in_eof && in_head == in_len && !ended_at_eof) {
            ended_at_eof = 1;
            avr_cycle_count_t stop = avr->cycle + (avr_cycle_count_t)(linger_ms * (F_CPU / 1000u));
            if (stop < end) end = stop;
        }
    }
    flush_out();
    fprintf(stderr, "rig_sim: %.3f ms simulated, %lu bytes in, %lu out, cpu state %d\n",
            avr->cycle / (F_CPU / 1000.0), bytes_in, bytes_out, state);
    return state == cpu_Crashed ? 3 : 0;
}
