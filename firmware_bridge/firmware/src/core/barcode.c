/* barcode.c - barcode runs (see barcode.h). */
#include "barcode.h"

uint8_t barcode_runs(uint32_t value, uint8_t start[BARCODE_MAX_RUNS],
                     uint8_t len[BARCODE_MAX_RUNS])
{
    uint8_t runs = 1;
    start[0] = 0;
    len[0] = 2;
    uint8_t in_run = 0;
    for (uint8_t i = 0; i < 32; i++) {
        if ((value >> i) & 1u) {
            if (!in_run) {
                start[runs] = (uint8_t)(3u + i);
                len[runs] = 0;
                runs++;
                in_run = 1;
            }
            len[runs - 1]++;
        } else {
            in_run = 0;
        }
    }
    return runs;
}
