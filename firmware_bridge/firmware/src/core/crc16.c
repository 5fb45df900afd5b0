/* crc16.c - CRC-16/CCITT-FALSE.
 *
 * On AVR this uses avr-libc's _crc_xmodem_update (the same polynomial,
 * non-reflected), as PROTOCOL.md suggests. Host builds have no such library
 * routine in libc, so the bitwise form is written out (it is the textbook
 * definition; the unit tests check it against the "123456789" -> 0x29B1
 * check value and against every shared vector). */
#include "crc16.h"

#if defined(__AVR__)
#include <util/crc16.h>

uint16_t crc16_update(uint16_t crc, const uint8_t *data, uint8_t n)
{
    while (n--)
        crc = _crc_xmodem_update(crc, *data++);
    return crc;
}

#else

uint16_t crc16_update(uint16_t crc, const uint8_t *data, uint8_t n)
{
    while (n--) {
        crc ^= (uint16_t)((uint16_t)*data++ << 8);
        for (uint8_t bit = 0; bit < 8; bit++) {
            uint16_t shifted = (uint16_t)(crc << 1);
            crc = (crc & 0x8000u) ? (uint16_t)(shifted ^ 0x1021u) : shifted;
        }
    }
    return crc;
}

#endif
