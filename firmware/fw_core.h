/*
 * handctl firmware: the protocol core (docs/serial-protocol.md, version 1).
 *
 * Plain C99 with no hardware access, so the same file is compiled by avr-gcc into the sketch
 * and by the host's gcc into a shared library the tests drive. The hardware layer
 * (handctl_fw.ino) feeds it received bytes, the time and sensor samples, and reads back what
 * to transmit and which servo pulses to generate. Nothing in here blocks or sleeps: time only
 * comes in as an argument (milliseconds since reset), so tests can run it on a simulated clock.
 */
#ifndef HANDCTL_FW_CORE_H
#define HANDCTL_FW_CORE_H

#include <stddef.h>
#include <stdint.h>

#ifdef __cplusplus
extern "C" {
#endif

#define FW_PROTOCOL_VERSION 1
#define FW_VERSION_MAJOR 1
#define FW_VERSION_MINOR 0

#define FW_MAX_SERVOS 8
#define FW_MAX_ANALOG 8
#define FW_MAX_PAYLOAD 64
#define FW_HEADER_BYTES 5 /* sync0, sync1, type, seq, len */
#define FW_FRAME_MAX (FW_HEADER_BYTES + FW_MAX_PAYLOAD + 2)
/* A frame not completed within this many ms of its first byte is dropped. */
#define FW_FRAME_TIMEOUT_MS 50
/* Room for a SENSORS reply behind eight FAULT 3 (8 x 7 + 29 = 85 bytes). */
#define FW_TX_CAPACITY 96

#define FW_SYNC0 0xA5
#define FW_SYNC1 0x5A

/* Message types. */
#define FW_PING 0x01
#define FW_SET_TARGETS 0x02
#define FW_READ_SENSORS 0x03
#define FW_CONFIGURE 0x04
#define FW_GET_STATUS 0x05
#define FW_PONG 0x81
#define FW_SENSORS 0x82
#define FW_ACK 0x84
#define FW_STATUS 0x85
#define FW_FAULT 0x8E
#define FW_NAK 0x8F

/* flags bits (SENSORS and STATUS). */
#define FW_FLAG_WATCHDOG 0x01   /* watchdog tripped since the last SENSORS */
#define FW_FLAG_RELAXED 0x02    /* no configured servo is being pulsed */
#define FW_FLAG_CONFIGURED 0x04 /* CONFIGURE received since reset */
#define FW_FLAG_ADC_OVERRUN 0x08

/* FAULT codes. */
#define FW_FAULT_WATCHDOG 1
#define FW_FAULT_RESET 2
#define FW_FAULT_PULSE_RANGE 3
#define FW_FAULT_RX_OVERFLOW 4

/* NAK reasons. */
#define FW_NAK_BAD_LENGTH 1
#define FW_NAK_UNKNOWN_TYPE 2
#define FW_NAK_OUT_OF_RANGE 3

#define FW_WATCHDOG_HOLD 0
#define FW_WATCHDOG_RELAX 1

/* Limits CONFIGURE accepts (anything else is refused with NAK 3, nothing changed). */
#define FW_SAMPLE_HZ_MIN 10
#define FW_SAMPLE_HZ_MAX 1000
#define FW_PULSE_LIMIT_MIN_US 100
#define FW_PULSE_LIMIT_MAX_US 3000

typedef struct {
    uint8_t n_servos;        /* 1..8 */
    uint8_t n_analog;        /* 0..8 */
    uint16_t watchdog_ms;    /* 0 = off */
    uint8_t watchdog_action; /* FW_WATCHDOG_HOLD or FW_WATCHDOG_RELAX */
    uint16_t sample_hz;      /* ADC sample sets per second */
    uint16_t pulse_min_us;   /* accepted pulse width range, microseconds */
    uint16_t pulse_max_us;
} fw_config;

typedef struct {
    fw_config cfg;

    /* Servo pulse widths in microseconds; 0 = no pulses (the servo goes limp). */
    uint16_t pulse_us[FW_MAX_SERVOS];
    /* Set whenever pulse_us or the servo count changes; the hardware layer clears it. */
    uint8_t pulses_dirty;

    /* Frame parser. */
    uint8_t rx_buf[FW_FRAME_MAX];
    uint8_t rx_len;        /* bytes of the candidate frame held in rx_buf */
    uint32_t rx_start_ms;  /* arrival of the candidate's first byte */

    /* Counters reported by STATUS (wrap at 65536). */
    uint16_t rx_frames;
    uint16_t rx_errors;
    uint16_t watchdog_trips;
    uint8_t last_fault;

    /* Watchdog: armed by the first valid frame after reset. */
    uint8_t wd_armed;
    uint8_t wd_tripped;        /* tripped and not yet cleared by a valid frame */
    uint8_t wd_since_sensors;  /* flag bit 0 */
    uint32_t last_valid_ms;
    uint8_t configured;

    /* Sensors: sums of the samples since the last SENSORS reply. */
    uint32_t adc_sum[FW_MAX_ANALOG];
    uint16_t adc_count;
    uint16_t adc_last[FW_MAX_ANALOG]; /* last reported mean, repeated when no new sample */
    uint8_t pads;                      /* latest pad bits */
    uint8_t adc_overrun;

    /* Bytes to transmit; the hardware layer sends and clears them (fw_tx_clear). */
    uint8_t tx_buf[FW_TX_CAPACITY];
    uint8_t tx_len;
    uint8_t tx_dropped; /* frames that did not fit (never expected; kept for diagnosis) */
} fw_state;

/* CRC-16/CCITT-FALSE (poly 0x1021, init 0xFFFF, no reflection, no final xor). */
uint16_t fw_crc16(const uint8_t *data, size_t n);

/* Reset to the defaults of the protocol and queue FAULT 2 with the MCU reset flags. */
void fw_init(fw_state *st, uint8_t reset_flags);

/* One received byte at time now_ms. Replies are queued in tx_buf. */
void fw_rx_byte(fw_state *st, uint8_t byte, uint32_t now_ms);
void fw_rx_bytes(fw_state *st, const uint8_t *bytes, size_t n, uint32_t now_ms);

/* Time passing: frame timeout and watchdog. Call often (every loop pass). */
void fw_poll(fw_state *st, uint32_t now_ms);

/* One sample set: counts[0 .. n_analog-1] (0..1023) and the pad bits read with it. */
void fw_add_sample(fw_state *st, const uint16_t *counts, uint8_t pads);
/* The hardware layer could not start a sample set in time (sets flag bit 3). */
void fw_adc_overrun(fw_state *st);
/* The hardware layer saw its receive buffer full: bytes were lost (FAULT 4). */
void fw_rx_overflow(fw_state *st);

/* Pulse to generate on servo i now, in microseconds (0 = none). */
uint16_t fw_output_pulse(const fw_state *st, uint8_t i);
uint8_t fw_flags(const fw_state *st);

/* Accessors, so callers other than C (the tests, through ctypes) need no struct layout. */
size_t fw_state_size(void);
size_t fw_tx_pending(const fw_state *st);
size_t fw_tx_take(fw_state *st, uint8_t *out, size_t max);
void fw_tx_clear(fw_state *st);
uint16_t fw_rx_frames(const fw_state *st);
uint16_t fw_rx_errors(const fw_state *st);
uint16_t fw_watchdog_trips(const fw_state *st);

#ifdef __cplusplus
}
#endif

#endif /* HANDCTL_FW_CORE_H */
