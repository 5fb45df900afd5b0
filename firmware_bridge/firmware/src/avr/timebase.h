/* timebase.h - the ATmega328P's 32-bit microsecond clock: Timer1 ticks of
 * 0.5 us extended by the overflow count (private to src/avr/). */
#ifndef VPG_TIMEBASE_H
#define VPG_TIMEBASE_H

#include <avr/io.h>
#include <stdint.h>

extern volatile uint32_t g_ovf; /* Timer1 overflows since boot */
extern volatile uint8_t g_wake; /* an interrupt has work for the main loop */

/* Overflow count that goes with a TCNT1 value read with interrupts disabled. */
static inline __attribute__((always_inline)) uint32_t ovf_at(uint16_t tcnt)
{
    uint32_t o = g_ovf;
    if ((TIFR1 & _BV(TOV1)) && tcnt < 0x8000u)
        o++; /* overflow happened but its interrupt has not run yet */
    return o;
}

/* Device microseconds (mod 2^32) of an overflow count and a TCNT1 value. */
static inline __attribute__((always_inline)) uint32_t us_of(uint32_t ovf, uint16_t tcnt)
{
    return (ovf << 15) | (tcnt >> 1);
}

#endif
