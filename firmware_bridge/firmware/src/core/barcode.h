/* barcode.h - the barcode pulse train of PROTOCOL.md section 5 as runs of
 * active bits: start bit (active, 2 bits), gap (1 bit), then the 32-bit
 * value LSB first, active = 1. Adjacent 1 bits merge into one run. */
#ifndef VPG_BARCODE_H
#define VPG_BARCODE_H

#include <stdint.h>

/* Worst case: the start run plus 16 runs for alternating bits. */
#define BARCODE_MAX_RUNS 17u
/* Length of the whole train in bit times: 2 + 1 + 32. */
#define BARCODE_TOTAL_BITS 35u

/* Fill start[k] (first bit time of run k, counted from the train's start)
 * and len[k] (bit times it lasts) for value. Returns the number of runs. */
uint8_t barcode_runs(uint32_t value, uint8_t start[BARCODE_MAX_RUNS],
                     uint8_t len[BARCODE_MAX_RUNS]);

#endif
