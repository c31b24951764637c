/*
 * handctl firmware: the protocol core. See fw_core.h and docs/serial-protocol.md.
 */
#include "fw_core.h"

#include <string.h>

#ifdef __AVR__
#include <util/crc16.h>
#endif

uint16_t fw_crc16(const uint8_t *data, size_t n)
{
    uint16_t crc = 0xFFFF;
    for (size_t k = 0; k < n; k++) {
#ifdef __AVR__
        /* avr-libc's XMODEM update is the same non-reflected 0x1021 step, in tuned asm. */
        crc = _crc_xmodem_update(crc, data[k]);
#else
        crc ^= (uint16_t)data[k] << 8;
        for (uint8_t bit = 0; bit < 8; bit++) {
            crc = (crc & 0x8000) ? (uint16_t)((crc << 1) ^ 0x1021) : (uint16_t)(crc << 1);
        }
#endif
    }
    return crc;
}

static uint16_t get_u16(const uint8_t *p)
{
    return (uint16_t)(p[0] | ((uint16_t)p[1] << 8));
}

static void put_u16(uint8_t *p, uint16_t v)
{
    p[0] = (uint8_t)(v & 0xFF);
    p[1] = (uint8_t)(v >> 8);
}

/* Queue one frame; a frame that does not fit is dropped whole, never truncated. */
static void send_frame(fw_state *st, uint8_t type, uint8_t seq, const uint8_t *payload,
                       uint8_t len)
{
    size_t total = (size_t)FW_HEADER_BYTES + len + 2;
    if (st->tx_len + total > FW_TX_CAPACITY) {
        st->tx_dropped++;
        return;
    }
    uint8_t *f = st->tx_buf + st->tx_len;
    f[0] = FW_SYNC0;
    f[1] = FW_SYNC1;
    f[2] = type;
    f[3] = seq;
    f[4] = len;
    if (len) {
        memcpy(f + FW_HEADER_BYTES, payload, len);
    }
    uint16_t crc = fw_crc16(f + 2, (size_t)3 + len);
    put_u16(f + FW_HEADER_BYTES + len, crc);
    st->tx_len = (uint8_t)(st->tx_len + total);
}

/* Unsolicited FAULTs carry seq 0: they answer no request. */
static void send_fault(fw_state *st, uint8_t seq, uint8_t code, uint8_t detail)
{
    uint8_t p[2] = {code, detail};
    st->last_fault = code;
    send_frame(st, FW_FAULT, seq, p, 2);
}

static void send_nak(fw_state *st, uint8_t seq, uint8_t type, uint8_t reason)
{
    uint8_t p[2] = {type, reason};
    st->rx_errors++;
    send_frame(st, FW_NAK, seq, p, 2);
}

uint8_t fw_flags(const fw_state *st)
{
    uint8_t flags = 0;
    if (st->wd_since_sensors) {
        flags |= FW_FLAG_WATCHDOG;
    }
    uint8_t pulsing = 0;
    for (uint8_t i = 0; i < st->cfg.n_servos; i++) {
        if (fw_output_pulse(st, i)) {
            pulsing = 1;
        }
    }
    if (!pulsing) {
        flags |= FW_FLAG_RELAXED;
    }
    if (st->configured) {
        flags |= FW_FLAG_CONFIGURED;
    }
    if (st->adc_overrun) {
        flags |= FW_FLAG_ADC_OVERRUN;
    }
    return flags;
}

static void reset_samples(fw_state *st)
{
    memset(st->adc_sum, 0, sizeof st->adc_sum);
    memset(st->adc_last, 0, sizeof st->adc_last);
    st->adc_count = 0;
}

static void send_sensors(fw_state *st, uint8_t seq, uint32_t now_ms)
{
    uint8_t p[4 + 1 + 2 * FW_MAX_ANALOG + 1];
    uint8_t n = st->cfg.n_analog;
    uint32_t ms = now_ms;
    p[0] = (uint8_t)ms;
    p[1] = (uint8_t)(ms >> 8);
    p[2] = (uint8_t)(ms >> 16);
    p[3] = (uint8_t)(ms >> 24);
    p[4] = fw_flags(st);
    for (uint8_t i = 0; i < n; i++) {
        uint32_t sum = st->adc_sum[i] + st->adc_count / 2;
        if (st->adc_count && sum <= 0xFFFF) {
            /* The usual case (a few dozen samples between replies): a 16-bit division, a
             * third of the 32-bit one's ~600 cycles on the AVR, eight times per reply. */
            st->adc_last[i] = (uint16_t)((uint16_t)sum / st->adc_count);
        } else if (st->adc_count) {
            st->adc_last[i] = (uint16_t)(sum / st->adc_count);
        }
        /* Either way: the mean of the samples since the last reply, rounded half up. */
        put_u16(p + 5 + 2 * i, st->adc_last[i]);
    }
    p[5 + 2 * n] = st->pads;
    memset(st->adc_sum, 0, sizeof st->adc_sum);
    st->adc_count = 0;
    st->wd_since_sensors = 0;
    st->adc_overrun = 0;
    send_frame(st, FW_SENSORS, seq, p, (uint8_t)(6 + 2 * n));
}

static uint8_t in_range(const fw_config *cfg, uint16_t pulse)
{
    return pulse == 0 || (pulse >= cfg->pulse_min_us && pulse <= cfg->pulse_max_us);
}

/* A frame with a good CRC, whatever its type: counted, feeds the watchdog, clears a trip. */
static void accept(fw_state *st, uint32_t now_ms)
{
    st->rx_frames++;
    st->last_valid_ms = now_ms;
    st->wd_armed = 1;
    st->wd_tripped = 0;
}

static void handle_set_targets(fw_state *st, uint8_t seq, const uint8_t *p, uint8_t len,
                               uint32_t now_ms)
{
    if (len != 2 * st->cfg.n_servos) {
        send_nak(st, seq, FW_SET_TARGETS, FW_NAK_BAD_LENGTH);
        return;
    }
    for (uint8_t i = 0; i < st->cfg.n_servos; i++) {
        uint16_t pulse = get_u16(p + 2 * i);
        if (in_range(&st->cfg, pulse)) {
            if (st->pulse_us[i] != pulse) {
                st->pulse_us[i] = pulse;
                st->pulses_dirty = 1;
            }
        } else {
            /* That servo keeps its last pulse; one FAULT per refused servo, and the cycle's
             * SENSORS reply still follows, so the host's read of the cycle is not lost. */
            send_fault(st, seq, FW_FAULT_PULSE_RANGE, i);
        }
    }
    send_sensors(st, seq, now_ms);
}

static void handle_configure(fw_state *st, uint8_t seq, const uint8_t *p, uint8_t len)
{
    if (len != 11) {
        send_nak(st, seq, FW_CONFIGURE, FW_NAK_BAD_LENGTH);
        return;
    }
    fw_config c;
    c.n_servos = p[0];
    c.n_analog = p[1];
    c.watchdog_ms = get_u16(p + 2);
    c.watchdog_action = p[4];
    c.sample_hz = get_u16(p + 5);
    c.pulse_min_us = get_u16(p + 7);
    c.pulse_max_us = get_u16(p + 9);
    if (c.n_servos < 1 || c.n_servos > FW_MAX_SERVOS || c.n_analog > FW_MAX_ANALOG ||
        c.watchdog_action > FW_WATCHDOG_RELAX || c.sample_hz < FW_SAMPLE_HZ_MIN ||
        c.sample_hz > FW_SAMPLE_HZ_MAX || c.pulse_min_us < FW_PULSE_LIMIT_MIN_US ||
        c.pulse_max_us > FW_PULSE_LIMIT_MAX_US || c.pulse_min_us >= c.pulse_max_us) {
        send_nak(st, seq, FW_CONFIGURE, FW_NAK_OUT_OF_RANGE); /* nothing changed */
        return;
    }
    st->cfg = c;
    /* Servos dropped from the count, or whose pulse the new range refuses, stop pulsing. */
    for (uint8_t i = 0; i < FW_MAX_SERVOS; i++) {
        if (i >= c.n_servos || !in_range(&c, st->pulse_us[i])) {
            st->pulse_us[i] = 0;
        }
    }
    st->pulses_dirty = 1;
    reset_samples(st);
    st->configured = 1;
    uint8_t ack = FW_CONFIGURE;
    send_frame(st, FW_ACK, seq, &ack, 1);
}

static void handle_frame(fw_state *st, uint32_t now_ms)
{
    uint8_t type = st->rx_buf[2];
    uint8_t seq = st->rx_buf[3];
    uint8_t len = st->rx_buf[4];
    const uint8_t *p = st->rx_buf + FW_HEADER_BYTES;

    accept(st, now_ms);
    switch (type) {
    case FW_PING:
        if (len) {
            send_nak(st, seq, type, FW_NAK_BAD_LENGTH);
        } else {
            uint8_t pong[5] = {FW_PROTOCOL_VERSION, FW_VERSION_MAJOR, FW_VERSION_MINOR,
                               FW_MAX_SERVOS, FW_MAX_ANALOG};
            send_frame(st, FW_PONG, seq, pong, 5);
        }
        break;
    case FW_SET_TARGETS:
        handle_set_targets(st, seq, p, len, now_ms);
        break;
    case FW_READ_SENSORS:
        if (len) {
            send_nak(st, seq, type, FW_NAK_BAD_LENGTH);
        } else {
            send_sensors(st, seq, now_ms);
        }
        break;
    case FW_CONFIGURE:
        handle_configure(st, seq, p, len);
        break;
    case FW_GET_STATUS:
        if (len) {
            send_nak(st, seq, type, FW_NAK_BAD_LENGTH);
        } else {
            uint8_t s[8];
            put_u16(s, st->rx_frames);
            put_u16(s + 2, st->rx_errors);
            put_u16(s + 4, st->watchdog_trips);
            s[6] = fw_flags(st);
            s[7] = st->last_fault;
            send_frame(st, FW_STATUS, seq, s, 8);
        }
        break;
    default:
        send_nak(st, seq, type, FW_NAK_UNKNOWN_TYPE);
        break;
    }
}

enum { STEP_MORE, STEP_REJECT, STEP_DONE };

/* Append one byte to the candidate frame; say whether it is now complete or rejected. */
static uint8_t step(fw_state *st, uint8_t b, uint32_t now_ms)
{
    if (st->rx_len == 0) {
        if (b == FW_SYNC0) {
            st->rx_buf[0] = b;
            st->rx_len = 1;
            st->rx_start_ms = now_ms;
        }
        return STEP_MORE;
    }
    if (st->rx_len == 1) {
        if (b == FW_SYNC1) {
            st->rx_buf[st->rx_len++] = b;
        } else if (b == FW_SYNC0) {
            st->rx_start_ms = now_ms; /* A5 A5 5A: the second A5 starts the frame */
        } else {
            st->rx_len = 0; /* noise, not a frame: not counted */
        }
        return STEP_MORE;
    }
    st->rx_buf[st->rx_len++] = b;
    if (st->rx_len < FW_HEADER_BYTES) {
        return STEP_MORE;
    }
    uint8_t len = st->rx_buf[4];
    if (len > FW_MAX_PAYLOAD) {
        return STEP_REJECT;
    }
    if (st->rx_len < FW_HEADER_BYTES + len + 2) {
        return STEP_MORE;
    }
    uint16_t crc = fw_crc16(st->rx_buf + 2, (size_t)3 + len);
    if (get_u16(st->rx_buf + FW_HEADER_BYTES + len) != crc) {
        return STEP_REJECT;
    }
    return STEP_DONE;
}

/*
 * Run bytes through the parser. A rejected candidate is counted, then the bytes after its
 * first sync byte are parsed again: a good frame that began inside a damaged or truncated
 * one (the host resent after a lost byte) is found, not thrown away with it.
 */
static void parse(fw_state *st, uint8_t *q, size_t n, uint32_t now_ms)
{
    size_t i = 0;
    while (i < n) {
        uint8_t r = step(st, q[i++], now_ms);
        if (r == STEP_DONE) {
            handle_frame(st, now_ms);
            st->rx_len = 0;
        } else if (r == STEP_REJECT) {
            st->rx_errors++;
            /* Each replay is shorter than the one before, so q never needs more than
             * FW_FRAME_MAX bytes; the guard only keeps a broken invariant from overrunning. */
            size_t keep = st->rx_len - 1u;
            size_t rest = n - i;
            if (keep + rest > FW_FRAME_MAX) {
                rest = FW_FRAME_MAX - keep;
            }
            memmove(q + keep, q + i, rest);
            memcpy(q, st->rx_buf + 1, keep);
            n = keep + rest;
            i = 0;
            st->rx_len = 0;
        }
    }
}

/* A candidate not completed within FW_FRAME_TIMEOUT_MS of its first byte is dropped and
 * counted like any rejected frame, and the bytes after its first are parsed again. */
static void check_frame_timeout(fw_state *st, uint32_t now_ms)
{
    if (st->rx_len && (uint32_t)(now_ms - st->rx_start_ms) > FW_FRAME_TIMEOUT_MS) {
        uint8_t q[FW_FRAME_MAX];
        size_t keep = st->rx_len - 1u;
        st->rx_errors++;
        memcpy(q, st->rx_buf + 1, keep);
        st->rx_len = 0;
        parse(st, q, keep, now_ms);
    }
}

void fw_rx_byte(fw_state *st, uint8_t byte, uint32_t now_ms)
{
    uint8_t q[FW_FRAME_MAX];
    check_frame_timeout(st, now_ms);
    q[0] = byte;
    parse(st, q, 1, now_ms);
}

void fw_rx_bytes(fw_state *st, const uint8_t *bytes, size_t n, uint32_t now_ms)
{
    for (size_t k = 0; k < n; k++) {
        fw_rx_byte(st, bytes[k], now_ms);
    }
}

void fw_poll(fw_state *st, uint32_t now_ms)
{
    check_frame_timeout(st, now_ms);
    if (st->cfg.watchdog_ms && st->wd_armed && !st->wd_tripped &&
        (uint32_t)(now_ms - st->last_valid_ms) >= st->cfg.watchdog_ms) {
        st->wd_tripped = 1;
        st->wd_since_sensors = 1;
        st->watchdog_trips++;
        if (st->cfg.watchdog_action == FW_WATCHDOG_RELAX) {
            /* Cleared, not suspended: after a lost link the servos stay limp until the host
             * sends new targets, instead of jumping back to the old ones. */
            memset(st->pulse_us, 0, sizeof st->pulse_us);
            st->pulses_dirty = 1;
        }
        send_fault(st, 0, FW_FAULT_WATCHDOG, st->cfg.watchdog_action);
    }
}

void fw_init(fw_state *st, uint8_t reset_flags)
{
    memset(st, 0, sizeof *st);
    st->cfg.n_servos = FW_MAX_SERVOS;
    st->cfg.n_analog = FW_MAX_ANALOG;
    st->cfg.watchdog_ms = 500;
    st->cfg.watchdog_action = FW_WATCHDOG_RELAX;
    st->cfg.sample_hz = 500;
    st->cfg.pulse_min_us = 500;
    st->cfg.pulse_max_us = 2500;
    st->pulses_dirty = 1;
    send_fault(st, 0, FW_FAULT_RESET, reset_flags);
}

void fw_add_sample(fw_state *st, const uint16_t *counts, uint8_t pads)
{
    /* 65535 samples of 1023 still fit the u32 sums; past that the mean is as good. */
    if (st->adc_count < 0xFFFF) {
        for (uint8_t i = 0; i < st->cfg.n_analog; i++) {
            st->adc_sum[i] += counts[i] > 1023 ? 1023 : counts[i];
        }
        st->adc_count++;
    }
    st->pads = pads;
}

void fw_adc_overrun(fw_state *st)
{
    st->adc_overrun = 1;
}

void fw_rx_overflow(fw_state *st)
{
    send_fault(st, 0, FW_FAULT_RX_OVERFLOW, 0);
}

uint16_t fw_output_pulse(const fw_state *st, uint8_t i)
{
    return i < st->cfg.n_servos ? st->pulse_us[i] : 0;
}

size_t fw_state_size(void)
{
    return sizeof(fw_state);
}

size_t fw_tx_pending(const fw_state *st)
{
    return st->tx_len;
}

size_t fw_tx_take(fw_state *st, uint8_t *out, size_t max)
{
    size_t n = st->tx_len < max ? st->tx_len : max;
    memcpy(out, st->tx_buf, n);
    memmove(st->tx_buf, st->tx_buf + n, st->tx_len - n);
    st->tx_len = (uint8_t)(st->tx_len - n);
    return n;
}

void fw_tx_clear(fw_state *st)
{
    st->tx_len = 0;
}

uint16_t fw_rx_frames(const fw_state *st)
{
    return st->rx_frames;
}

uint16_t fw_rx_errors(const fw_state *st)
{
    return st->rx_errors;
}

uint16_t fw_watchdog_trips(const fw_state *st)
{
    return st->watchdog_trips;
}
