/* crc16.h - CRC-16/CCITT-FALSE (poly 0x1021, init 0xFFFF, no reflection, no
 * final XOR), the frame check of PROTOCOL.md section 3. */
#ifndef VPG_CRC16_H
#define VPG_CRC16_H

#include <stdint.h>

#define CRC16_INIT 0xFFFFu

/* CRC of n bytes at data, continuing from crc (CRC16_INIT for a new one). */
uint16_t crc16_update(uint16_t crc, const uint8_t *data, uint8_t n);

#endif
