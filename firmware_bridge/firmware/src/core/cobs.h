/* cobs.h - Consistent Overhead Byte Stuffing (Cheshire & Baker), for frames
 * of at most 254 bytes (one code block is enough; PROTOCOL.md payloads are
 * <= 66 bytes with the CRC). */
#ifndef VPG_COBS_H
#define VPG_COBS_H

#include <stdint.h>

/* Encode n (<= 254) bytes of in into out (n + 1 bytes, no zero byte, no
 * delimiter). Returns the encoded length n + 1. */
uint8_t cobs_encode(const uint8_t *in, uint8_t n, uint8_t *out);

/* Decode n encoded bytes (no delimiter) of in into out (<= n - 1 bytes;
 * out may equal in). Returns the decoded length, or -1 when the encoding is
 * invalid (a zero byte, or a code that points past the end). */
int16_t cobs_decode(const uint8_t *in, uint8_t n, uint8_t *out);

#endif
