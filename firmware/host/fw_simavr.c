/*
 * Runs the built firmware (firmware.elf) on simavr's ATmega328P model and lets a script drive
 * it: bytes into the UART, voltages on the ADC inputs, levels on the pad pins. Everything the
 * firmware does back is printed: UART bytes and the servo pulses seen on its pins, all on the
 * simulated clock, so tests can check frame handling, ADC means, pulse widths and the
 * watchdog without a board.
 *
 *   fw_simavr FIRMWARE.elf [FREQ_HZ] < script
 *
 * Script lines, times in microseconds of simulated time, in nondecreasing order:
 *   T send HEX           bytes to the UART from T on (at the line rate the firmware set)
 *   T adc CH MILLIVOLTS  voltage on analog input CH
 *   T pin PORT BIT LEVEL drive an input pin (port letter B, C or D)
 *   T end                stop
 * Output lines:
 *   rx T HH              a byte the firmware sent (T when simavr's UART took it)
 *   pulse PIN START WIDTH a high pulse on a servo pin (Arduino pin number), microseconds
 *   stop T STATE         the run ended (STATE: end, done, crashed)
 */
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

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

static void on_uart_out(struct avr_irq_t *irq, uint32_t value, void *param)
{
    (void)irq;
    (void)param;
    printf("rx %llu %02x\n", (unsigned long long)now_us(), value & 0xFF);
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
    avr->frequency = argc > 2 ? (uint32_t)strtoul(argv[2], NULL, 10) : 16000000u;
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
    avr_irq_t *uart_in = avr_io_getirq(avr, AVR_IOCTL_UART_GETIRQ('0'), UART_IRQ_INPUT);
    for (int i = 0; i < 8; i++) {
        avr_irq_register_notify(
            avr_io_getirq(avr, AVR_IOCTL_IOPORT_GETIRQ(SERVO_PINS[i].port), SERVO_PINS[i].bit),
            on_servo_pin, (void *)(intptr_t)i);
    }

    event_t *ev;
    size_t n_ev = read_script(&ev), next = 0;
    /* Bytes waiting for the UART: the current send event and how far into it. */
    size_t send_ev = (size_t)-1, send_pos = 0;
    const char *why = "end";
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
