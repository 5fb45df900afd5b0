/* cobs.c - COBS encode/decode. There is no maintained C COBS library in
 * Debian's avr-libc/libc; this is the standard algorithm, written here. */
#include "cobs.h"

uint8_t cobs_encode(const uint8_t *in, uint8_t n, uint8_t *out)
{
    uint8_t code_at = 0; /* index of the current block's code byte */
    uint8_t code = 1;
    uint8_t w = 1;
    for (uint8_t i = 0; i < n; i++) {
        if (in[i] == 0) {
            out[code_at] = code;
            code_at = w++;
            code = 1;
        } else {
            out[w++] = in[i];
            code++;
        }
    }
    out[code_at] = code;
    return w;
}

int16_t cobs_decode(const uint8_t *in, uint8_t n, uint8_t *out)
{
    uint8_t r = 0;
    uint8_t w = 0;
    while (r < n) {
        uint8_t code = in[r];
        if (code == 0 || (uint16_t)r + code > n)
            return -1;
        r++;
        for (uint8_t k = 1; k < code; k++) {
            if (in[r] == 0)
                return -1;
            out[w++] = in[r++];
        }
        if (code != 0xFF && r < n)
            out[w++] = 0;
    }
    return w;
}
