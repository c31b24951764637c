/*
 * Runs the built firmware (firmware.elf) on simavr's ATmega328P model and lets a script drive
 * it: bytes into the UART, voltages on the ADC inputs, levels on the pad pins. Everything the
 * firmware does back is printed: UART bytes and the servo pulses seen on its pins, all on the
 * simulated clock, so tests can check frame handling, ADC means, pulse widths and the
 * watchdog without a board.
 *
 *   fw_simavr FIRMWARE.elf [FREQ_HZ] < script
 *   fw_simavr FIRMWARE.elf --pty LINK [--adc CH=MILLIVOLTS]... [--seconds S]
 *
 * The second form bridges the simulated UART to a pseudo-terminal (LINK is made a symlink to
 * it) and runs no faster than real time, so handctl's serial driver can talk to the firmware
 * image as to a board on a USB port. It runs for S simulated seconds (default: until killed).
 *
 * Script lines, times in microseconds of simulated time, in nondecreasing order:
 *   T send HEX           bytes to the UART from T on (at the line rate the firmware set)
 *   T adc CH MILLIVOLTS  voltage on analog input CH
 *   T pin PORT BIT LEVEL drive an input pin (port letter B, C or D)
 *   T end                stop
 * Output lines:
 *   rx T HH              a byte the firmware sent (T when simavr's UART took it)
 *   pulse PIN START WIDTH a high pulse on a servo pin (Arduino pin number), microseconds
 *   adc T CH             the ADC sampled analog input CH
 *   stop T STATE         the run ended (STATE: end, done, crashed)
 */
#define _XOPEN_SOURCE 600
#define _DEFAULT_SOURCE
#include <errno.h>
#include <fcntl.h>
#include <signal.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <termios.h>
#include <time.h>
#include <unistd.h>

#include "avr_adc.h"
#include "avr_ioport.h"
#include "avr_uart.h"
#include "sim_avr.h"
#include "sim_elf.h"
#include "sim_irq.h"
#include "sim_time.h"

enum { EV_SEND, EV_ADC, EV_PIN, EV_END };

typedef struct {
    uint64_t t_us;
    int kind;
    int a, b, c;
    uint8_t *bytes;
    size_t n;
} event_t;

static avr_t *avr;
static int uart_xoff;
static uint8_t ext_mask[26], ext_value[26]; /* externally driven input pins, per port */

/* Servo pins 2..9 of the Uno: PD2..PD7, PB0, PB1. */
static const struct {
    char port;
    int bit;
    int arduino_pin;
} SERVO_PINS[8] = {{'D', 2, 2}, {'D', 3, 3}, {'D', 4, 4}, {'D', 5, 5},
                   {'D', 6, 6}, {'D', 7, 7}, {'B', 0, 8}, {'B', 1, 9}};
static uint64_t rise_us[8];
static int high[8];

static uint64_t now_us(void)
{
    return avr_cycles_to_usec(avr, avr->cycle);
}

static int pty_fd = -1; /* pty mode: the master side */

static void on_uart_out(struct avr_irq_t *irq, uint32_t value, void *param)
{
    (void)irq;
    (void)param;
    if (pty_fd >= 0) {
        uint8_t b = (uint8_t)value;
        /* With nobody reading, a full pty drops the byte, as a real line would lose it. */
        if (write(pty_fd, &b, 1) < 0 && errno != EAGAIN) {
            perror("fw_simavr: pty write");
        }
    } else {
        printf("rx %llu %02x\n", (unsigned long long)now_us(), value & 0xFF);
    }
}

/* simavr raises this when a conversion samples its input; the value is an avr_adc_mux_t
 * (kind in bits 0-2, gain 3-10, diff 11-18, src from bit 19). */
static void on_adc_sample(struct avr_irq_t *irq, uint32_t value, void *param)
{
    (void)irq;
    (void)param;
    if (pty_fd < 0) {
        printf("adc %llu %u\n", (unsigned long long)now_us(), value >> 19);
    }
}

static void on_xon(struct avr_irq_t *irq, uint32_t value, void *param)
{
    (void)irq;
    (void)value;
    (void)param;
    uart_xoff = 0;
}

static void on_xoff(struct avr_irq_t *irq, uint32_t value, void *param)
{
    (void)irq;
    (void)value;
    (void)param;
    uart_xoff = 1;
}

static void on_servo_pin(struct avr_irq_t *irq, uint32_t value, void *param)
{
    (void)irq;
    int i = (int)(intptr_t)param;
    if (value && !high[i]) {
        high[i] = 1;
        rise_us[i] = now_us();
    } else if (!value && high[i]) {
        high[i] = 0;
        if (pty_fd >= 0) {
            return; /* pty mode: nobody reads stdout while the host talks */
        }
        printf("pulse %d %llu %llu\n", SERVO_PINS[i].arduino_pin, (unsigned long long)rise_us[i],
               (unsigned long long)(now_us() - rise_us[i]));
    }
}

static uint8_t *parse_hex(const char *s, size_t *n)
{
    size_t len = strlen(s);
    uint8_t *out = malloc(len / 2 + 1);
    size_t k = 0;
    for (size_t i = 0; i + 1 < len; i += 2) {
        unsigned v;
        if (sscanf(s + i, "%2x", &v) != 1) {
            break;
        }
        out[k++] = (uint8_t)v;
    }
    *n = k;
    return out;
}

static size_t read_script(event_t **out)
{
    size_t cap = 64, n = 0;
    event_t *ev = malloc(cap * sizeof *ev);
    char line[8192];
    while (fgets(line, sizeof line, stdin)) {
        unsigned long long t;
        char cmd[16], arg[8000];
        if (sscanf(line, "%llu %15s", &t, cmd) != 2) {
            continue;
        }
        if (n == cap) {
            cap *= 2;
            ev = realloc(ev, cap * sizeof *ev);
        }
        event_t *e = &ev[n];
        memset(e, 0, sizeof *e);
        e->t_us = t;
        if (!strcmp(cmd, "send") && sscanf(line, "%*u %*s %7999s", arg) == 1) {
            e->kind = EV_SEND;
            e->bytes = parse_hex(arg, &e->n);
        } else if (!strcmp(cmd, "adc") && sscanf(line, "%*u %*s %d %d", &e->a, &e->b) == 2) {
            e->kind = EV_ADC;
        } else if (!strcmp(cmd, "pin")) {
            char port;
            if (sscanf(line, "%*u %*s %c %d %d", &port, &e->b, &e->c) != 3 || port < 'A' ||
                port > 'Z' || e->b < 0 || e->b > 7) {
                fprintf(stderr, "fw_simavr: bad pin line: %s", line);
                exit(2);
            }
            e->kind = EV_PIN;
            e->a = port;
        } else if (!strcmp(cmd, "end")) {
            e->kind = EV_END;
        } else {
            fprintf(stderr, "fw_simavr: bad script line: %s", line);
            exit(2);
        }
        n++;
    }
    *out = ev;
    return n;
}

static volatile sig_atomic_t stop_requested;

static void on_signal(int sig)
{
    (void)sig;
    stop_requested = 1;
}

static double wall_s(void)
{
    struct timespec ts;
    clock_gettime(CLOCK_MONOTONIC, &ts);
    return (double)ts.tv_sec + ts.tv_nsec / 1e9;
}

/* Bridge the UART to a pty at LINK until stopped; simulated time never runs ahead of the
 * wall clock (the firmware's own timing, 50 ms frame timeout and watchdog, stays honest). */
static int run_pty(avr_irq_t *uart_in, const char *link, double seconds)
{
    int master = posix_openpt(O_RDWR | O_NOCTTY);
    if (master < 0 || grantpt(master) || unlockpt(master)) {
        perror("fw_simavr: pty");
        return 2;
    }
    const char *slave_name = ptsname(master);
    /* Raw mode on the slave, kept open so the master never sees a hang-up between clients. */
    int slave = open(slave_name, O_RDWR | O_NOCTTY);
    struct termios tio;
    if (slave < 0 || tcgetattr(slave, &tio)) {
        perror("fw_simavr: pty slave");
        return 2;
    }
    cfmakeraw(&tio);
    tcsetattr(slave, TCSANOW, &tio);
    fcntl(master, F_SETFL, fcntl(master, F_GETFL) | O_NONBLOCK);
    unlink(link);
    if (symlink(slave_name, link)) {
        perror("fw_simavr: symlink");
        return 2;
    }
    pty_fd = master;
    signal(SIGTERM, on_signal);
    signal(SIGINT, on_signal);
    printf("pty %s %s\n", link, slave_name);
    fflush(stdout);

    uint8_t inbuf[256];
    size_t in_len = 0, in_pos = 0;
    double t0 = wall_s();
    avr_cycle_count_t next_check = 0, check_every = avr_usec_to_cycles(avr, 50);
    const char *why = "end";
    while (!stop_requested) {
        int state = avr_run(avr);
        if (state == cpu_Done || state == cpu_Crashed) {
            why = state == cpu_Done ? "done" : "crashed";
            break;
        }
        /* Poll the pty every 50 us of simulated time, not after every instruction. */
        if (avr->cycle < next_check) {
            continue;
        }
        next_check = avr->cycle + check_every;
        uint64_t t = now_us();
        if (seconds > 0 && t >= (uint64_t)(seconds * 1e6)) {
            break;
        }
        if (in_pos == in_len) {
            ssize_t n = read(master, inbuf, sizeof inbuf);
            in_len = n > 0 ? (size_t)n : 0;
            in_pos = 0;
        }
        if (in_pos < in_len && !uart_xoff) {
            avr_raise_irq(uart_in, inbuf[in_pos++]);
        }
        double ahead = (double)t / 1e6 - (wall_s() - t0);
        if (ahead > 0.002) {
            usleep((useconds_t)(ahead * 1e6));
        }
    }
    unlink(link);
    printf("stop %llu %s\n", (unsigned long long)now_us(), why);
    return 0;
}

int main(int argc, char **argv)
{
    if (argc < 2) {
        fprintf(stderr, "usage: fw_simavr FIRMWARE.elf [FREQ_HZ] < script\n");
        return 2;
    }
    elf_firmware_t fw;
    memset(&fw, 0, sizeof fw);
    if (elf_read_firmware(argv[1], &fw) != 0) {
        fprintf(stderr, "fw_simavr: cannot read %s\n", argv[1]);
        return 2;
    }
    avr = avr_make_mcu_by_name("atmega328p");
    if (!avr) {
        fprintf(stderr, "fw_simavr: simavr has no atmega328p\n");
        return 2;
    }
    avr_init(avr);
    avr_load_firmware(avr, &fw);
    const char *pty_link = NULL;
    double seconds = 0;
    int adc_ch[8], adc_mv[8], n_adc = 0;
    uint32_t freq = 16000000u;
    for (int k = 2; k < argc; k++) {
        if (!strcmp(argv[k], "--pty") && k + 1 < argc) {
            pty_link = argv[++k];
        } else if (!strcmp(argv[k], "--seconds") && k + 1 < argc) {
            seconds = atof(argv[++k]);
        } else if (!strcmp(argv[k], "--adc") && k + 1 < argc && n_adc < 8 &&
                   sscanf(argv[k + 1], "%d=%d", &adc_ch[n_adc], &adc_mv[n_adc]) == 2) {
            k++;
            n_adc++;
        } else if (argv[k][0] != '-') {
            freq = (uint32_t)strtoul(argv[k], NULL, 10);
        } else {
            fprintf(stderr, "fw_simavr: unknown argument %s\n", argv[k]);
            return 2;
        }
    }
    avr->frequency = freq;
    avr->vcc = avr->avcc = avr->aref = 5000; /* millivolts, a 5 V board */
    avr->log = 1;                             /* errors only */

    uint32_t flags = 0;
    avr_ioctl(avr, AVR_IOCTL_UART_GET_FLAGS('0'), &flags);
    flags &= ~(uint32_t)(AVR_UART_FLAG_STDIO | AVR_UART_FLAG_POLL_SLEEP);
    avr_ioctl(avr, AVR_IOCTL_UART_SET_FLAGS('0'), &flags);
    avr_irq_register_notify(avr_io_getirq(avr, AVR_IOCTL_UART_GETIRQ('0'), UART_IRQ_OUTPUT),
                            on_uart_out, NULL);
    avr_irq_register_notify(avr_io_getirq(avr, AVR_IOCTL_UART_GETIRQ('0'), UART_IRQ_OUT_XON),
                            on_xon, NULL);
    avr_irq_register_notify(avr_io_getirq(avr, AVR_IOCTL_UART_GETIRQ('0'), UART_IRQ_OUT_XOFF),
                            on_xoff, NULL);
    avr_irq_register_notify(avr_io_getirq(avr, AVR_IOCTL_ADC_GETIRQ, ADC_IRQ_OUT_TRIGGER),
                            on_adc_sample, NULL);
    avr_irq_t *uart_in = avr_io_getirq(avr, AVR_IOCTL_UART_GETIRQ('0'), UART_IRQ_INPUT);
    for (int i = 0; i < 8; i++) {
        avr_irq_register_notify(
            avr_io_getirq(avr, AVR_IOCTL_IOPORT_GETIRQ(SERVO_PINS[i].port), SERVO_PINS[i].bit),
            on_servo_pin, (void *)(intptr_t)i);
    }

    for (int k = 0; k < n_adc; k++) {
        avr_raise_irq(avr_io_getirq(avr, AVR_IOCTL_ADC_GETIRQ, ADC_IRQ_ADC0 + adc_ch[k]),
                      (uint32_t)adc_mv[k]);
    }
    if (pty_link) {
        return run_pty(uart_in, pty_link, seconds);
    }

    event_t *ev;
    size_t n_ev = read_script(&ev), next = 0;
    /* Bytes waiting for the UART: the current send event and how far into it. */
    size_t send_ev = (size_t)-1, send_pos = 0;
    const char *why = "end";
    avr_cycle_count_t next_check = 0, check_every = avr_usec_to_cycles(avr, 5);
    for (;;) {
        int state = avr_run(avr);
        if (state == cpu_Done) {
            why = "done";
            break;
        }
        if (state == cpu_Crashed) {
            why = "crashed";
            break;
        }
        /* Script events and UART input are looked at every 5 us of simulated time. */
        if (avr->cycle < next_check) {
            continue;
        }
        next_check = avr->cycle + check_every;
        uint64_t t = now_us();
        int stop = 0;
        while (next < n_ev && ev[next].t_us <= t && send_ev == (size_t)-1) {
            event_t *e = &ev[next++];
            if (e->kind == EV_SEND) {
                send_ev = (size_t)(e - ev);
                send_pos = 0;
            } else if (e->kind == EV_ADC) {
                avr_raise_irq(avr_io_getirq(avr, AVR_IOCTL_ADC_GETIRQ, ADC_IRQ_ADC0 + e->a),
                              (uint32_t)e->b);
            } else if (e->kind == EV_PIN) {
                /* An external driver, not a one-off level: simavr re-applies the internal
                 * pull-up on every PORT write unless the pin is marked externally driven. */
                int port = e->a - 'A';
                ext_mask[port] |= (uint8_t)(1u << e->b);
                ext_value[port] = (uint8_t)((ext_value[port] & ~(1u << e->b)) |
                                            ((e->c ? 1u : 0u) << e->b));
                avr_ioport_external_t ext = {.name = (unsigned)e->a, .mask = ext_mask[port],
                                             .value = ext_value[port]};
                avr_ioctl(avr, AVR_IOCTL_IOPORT_SET_EXTERNAL(e->a), &ext);
                avr_raise_irq(avr_io_getirq(avr, AVR_IOCTL_IOPORT_GETIRQ(e->a), e->b),
                              (uint32_t)e->c);
            } else {
                stop = 1;
                break;
            }
        }
        if (stop) {
            break;
        }
        /* The UART model paces the bytes at the configured baud rate; XOFF says its input
         * FIFO is full. */
        if (send_ev != (size_t)-1 && !uart_xoff) {
            avr_raise_irq(uart_in, ev[send_ev].bytes[send_pos++]);
            if (send_pos >= ev[send_ev].n) {
                send_ev = (size_t)-1;
            }
        }
    }
    printf("stop %llu %s\n", (unsigned long long)now_us(), why);
    return 0;
}
