/*
 * handctl firmware: the hardware layer.
 *
 * Everything the protocol decides lives in fw_core.c; this file only moves bytes, time and
 * samples between it and the ATmega: servo pulses from a Timer1 compare interrupt, ACS712
 * currents from an interrupt-driven ADC sweep at the configured sample rate, pads from
 * digital pins, frames over the hardware serial port. loop() never blocks on anything but a
 * full serial transmit buffer, so a reply leaves within one byte time of its request.
 */
#include <avr/interrupt.h>
#include <avr/io.h>
#include <util/atomic.h>

#include "fw_core.h"
#include "fw_pins.h"

static fw_state st;

/* ---- reset cause ------------------------------------------------------------------------
 * Optiboot (Uno) clears MCUSR before starting the sketch and hands its value over in r2, so
 * r2 is saved before the C runtime touches it. Without a bootloader MCUSR itself is kept. */
uint8_t boot_mcusr __attribute__((section(".noinit")));
extern "C" void save_reset_flags(void) __attribute__((naked, used, section(".init0")));
extern "C" void save_reset_flags(void)
{
    __asm__ __volatile__("sts %0, r2\n" : "=m"(boot_mcusr));
}

/* ---- servo pulses -----------------------------------------------------------------------
 * Timer1 runs at F_CPU / 8 (0.5 us per tick at 16 MHz) in normal mode. Each compare match
 * ends the current channel's pulse and starts the next one, so the eight pulses follow one
 * another; after the last the frame is padded to 20 ms (50 Hz, the servos' frame rate). A
 * channel without a pulse takes a short idle slot instead. */
#define TICKS_PER_US (F_CPU / 8000000UL)
#define FRAME_TICKS ((uint16_t)(20000UL * TICKS_PER_US))
#define IDLE_SLOT_TICKS ((uint16_t)(50UL * TICKS_PER_US))
#define GAP_TICKS ((uint16_t)(8UL * TICKS_PER_US))
/* A pulse ends one interrupt entry after its compare match but was timed from a TCNT1 read
 * taken just after the pin rose: about 64 CPU cycles (8 ticks) too long, measured in simavr
 * (tests/test_firmware.py checks the widths). */
#define TRIM_TICKS 8u

static volatile uint16_t servo_ticks[FW_MAX_SERVOS]; /* 0 = no pulse */
static volatile uint8_t *servo_port[FW_MAX_SERVOS];
static uint8_t servo_mask[FW_MAX_SERVOS];
static volatile int8_t servo_chan = -1;

ISR(TIMER1_COMPA_vect)
{
    int8_t c = servo_chan;
    if (c < 0) {
        TCNT1 = 0; /* a new 20 ms frame */
    } else {
        /* Cleared unconditionally: the pulse may have been switched off while it ran. */
        *servo_port[c] &= (uint8_t)~servo_mask[c];
    }
    c++;
    if (c < FW_MAX_SERVOS) {
        uint16_t t = servo_ticks[c];
        if (t) {
            *servo_port[c] |= servo_mask[c];
            OCR1A = TCNT1 + t;
        } else {
            OCR1A = TCNT1 + IDLE_SLOT_TICKS;
        }
    } else {
        uint16_t now = TCNT1;
        OCR1A = (uint16_t)(now + GAP_TICKS) < FRAME_TICKS ? FRAME_TICKS : (uint16_t)(now + GAP_TICKS);
        c = -1;
    }
    servo_chan = c;
}

static void apply_pulses(void)
{
    if (!st.pulses_dirty) {
        return;
    }
    st.pulses_dirty = 0;
    uint16_t t[FW_MAX_SERVOS];
    for (uint8_t i = 0; i < FW_MAX_SERVOS; i++) {
        uint16_t us = fw_output_pulse(&st, i);
        t[i] = us ? (uint16_t)(us * TICKS_PER_US - TRIM_TICKS) : 0;
    }
    ATOMIC_BLOCK(ATOMIC_RESTORESTATE)
    {
        for (uint8_t i = 0; i < FW_MAX_SERVOS; i++) {
            servo_ticks[i] = t[i];
        }
    }
}

static void servo_begin(void)
{
    for (uint8_t i = 0; i < FW_MAX_SERVOS; i++) {
        pinMode(SERVO_PINS[i], OUTPUT);
        digitalWrite(SERVO_PINS[i], LOW);
        servo_port[i] = portOutputRegister(digitalPinToPort(SERVO_PINS[i]));
        servo_mask[i] = digitalPinToBitMask(SERVO_PINS[i]);
    }
    /* The Arduino core set Timer1 up for analogWrite; take it over (pins 9 and 10 lose PWM,
     * which nothing here uses). */
    TCCR1A = 0;
    TCCR1B = _BV(CS11);
    TCNT1 = 0;
    OCR1A = FRAME_TICKS;
    TIFR1 = _BV(OCF1A);
    TIMSK1 |= _BV(OCIE1A);
}

/* ---- current sensors and pads -----------------------------------------------------------
 * One sample set is a sweep over the configured analog channels, one conversion after the
 * other in the ADC interrupt (~104 us each at the core's 125 kHz ADC clock), started at the
 * configured rate from loop(). */
static volatile uint16_t adc_val[FW_MAX_ANALOG];
static volatile uint8_t adc_ch, adc_n, adc_busy, adc_done;
static uint8_t sample_pads;
static uint32_t next_sample_us;

static inline void adc_start(uint8_t ch)
{
    ADMUX = _BV(REFS0) | (ch & 0x07); /* AVcc reference: the ACS712 runs on the same 5 V */
#ifdef MUX5
    ADCSRB &= (uint8_t)~_BV(MUX5); /* Mega: channels 0-7 */
#endif
    ADCSRA |= _BV(ADSC);
}

ISR(ADC_vect)
{
    uint8_t c = adc_ch;
    adc_val[c] = ADC;
    if (++c < adc_n) {
        adc_ch = c;
        adc_start(c);
    } else {
        adc_busy = 0;
        adc_done = 1;
    }
}

static uint8_t read_pads(void)
{
    uint8_t bits = 0;
    for (uint8_t i = 0; i < N_PAD_PINS; i++) {
        uint8_t level = digitalRead(PAD_PINS[i]) == HIGH;
        if (level != PAD_ACTIVE_LOW) {
            bits |= (uint8_t)(1u << i);
        }
    }
    return bits;
}

static uint8_t sample_pending; /* a sweep came due while the last one still ran */

static void start_sweep(void)
{
    sample_pads = read_pads();
    if (st.cfg.n_analog == 0) {
        fw_add_sample(&st, NULL, sample_pads);
        return;
    }
    adc_n = st.cfg.n_analog;
    adc_ch = 0;
    adc_busy = 1;
    adc_start(0);
}

/* Sweeps come due on a fixed grid, so the mean rate is exactly sample_hz. One that comes due
 * while the last still runs (the loop was busy with a frame) starts as soon as it ends; only
 * a second one in that time means sampling cannot keep up (flag bit 3). */
static void sample_tick(void)
{
    uint32_t now = micros();
    if ((int32_t)(now - next_sample_us) < 0) {
        return;
    }
    uint32_t period = 1000000UL / st.cfg.sample_hz;
    next_sample_us += period;
    if ((int32_t)(now - next_sample_us) > (int32_t)period) {
        next_sample_us = now + period; /* far behind (a long transmit): resume, don't burst */
    }
    if (adc_busy || adc_done) {
        if (sample_pending) {
            fw_adc_overrun(&st);
        }
        sample_pending = 1;
        return;
    }
    start_sweep();
}

static void collect_sample(void)
{
    if (!adc_done) {
        return;
    }
    uint16_t v[FW_MAX_ANALOG];
    uint8_t n;
    ATOMIC_BLOCK(ATOMIC_RESTORESTATE)
    {
        n = adc_n;
        for (uint8_t i = 0; i < n; i++) {
            v[i] = adc_val[i];
        }
        adc_done = 0;
    }
    if (n == st.cfg.n_analog) { /* a set from before a CONFIGURE is dropped */
        fw_add_sample(&st, v, sample_pads);
    }
    if (sample_pending) {
        sample_pending = 0;
        start_sweep();
    }
}

/* ---- serial -------------------------------------------------------------------------------*/
static uint8_t rx_full_reported;

static void flush_tx(void)
{
    if (st.tx_len) {
        Serial.write(st.tx_buf, st.tx_len);
        fw_tx_clear(&st);
    }
}

static void serial_rx(void)
{
    int avail = Serial.available();
    /* HardwareSerial drops bytes silently once its ring is full: a full ring is the only
     * sign of loss it gives, reported once per episode. */
    if (avail >= SERIAL_RX_BUFFER_SIZE - 1) {
        if (!rx_full_reported) {
            fw_rx_overflow(&st);
            rx_full_reported = 1;
        }
    } else if (avail < SERIAL_RX_BUFFER_SIZE / 2) {
        rx_full_reported = 0;
    }
    while (Serial.available() > 0) {
        fw_rx_byte(&st, (uint8_t)Serial.read(), millis());
        flush_tx();
        apply_pulses();
    }
}

void setup()
{
    uint8_t reset_flags = MCUSR ? MCUSR : boot_mcusr;
    MCUSR = 0;
    fw_init(&st, reset_flags);
    servo_begin();
    for (uint8_t i = 0; i < N_PAD_PINS; i++) {
        pinMode(PAD_PINS[i], PAD_ACTIVE_LOW ? INPUT_PULLUP : INPUT);
    }
    ADCSRA |= _BV(ADIE);
    Serial.begin(FW_BAUD);
    apply_pulses();
    flush_tx(); /* FAULT 2: the host learns the board has (re)started */
    next_sample_us = micros();
}

void loop()
{
    serial_rx();
    fw_poll(&st, millis());
    flush_tx();
    apply_pulses();
    sample_tick();
    collect_sample();
}
