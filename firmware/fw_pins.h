/*
 * handctl firmware: pin assignment per board (see README.md for the wiring).
 *
 * Servo i is motor i of the hand profile, analog channel i is its ACS712 sensor, pad bit i is
 * digital pad input i. The same table serves the Uno and the Nano (both ATmega328P); the
 * Mega 2560 keeps the servo and analog pins and has room for all eight pads.
 */
#ifndef HANDCTL_FW_PINS_H
#define HANDCTL_FW_PINS_H

#include <stdint.h>

/* Servo signal pins (Timer1 sequences them; no PWM hardware is used). */
static const uint8_t SERVO_PINS[8] = {2, 3, 4, 5, 6, 7, 8, 9};

#if defined(__AVR_ATmega2560__) || defined(__AVR_ATmega1280__)
/* Fingertip pads: every pin is free on a Mega. */
static const uint8_t PAD_PINS[] = {22, 23, 24, 25, 26, 27, 28, 29};
#else
/* ATmega328P: D0/D1 are the serial line, D2-D9 the servos, A0-A7 the sensors (A6, A7 exist
 * on the Nano and Pro Mini only), which leaves D10-D13 for pads. */
static const uint8_t PAD_PINS[] = {10, 11, 12, 13};
#endif
#define N_PAD_PINS (sizeof PAD_PINS / sizeof PAD_PINS[0])

/* A pad pulls its pin to ground when pressed (QTC pad between pin and GND, internal
 * pull-up), so a low pin is a set bit. Build with -DPAD_ACTIVE_LOW=0 for pads that drive
 * the pin high. */
#ifndef PAD_ACTIVE_LOW
#define PAD_ACTIVE_LOW 1
#endif

#ifndef FW_BAUD
#define FW_BAUD 115200
#endif

#endif /* HANDCTL_FW_PINS_H */
