/* fuzz_framer.c - fuzz harness of the device's receive path: arbitrary bytes
 * into the core (framer, COBS, CRC, type and length checks, every message
 * handler) on the simulated board. The invariants checked besides the
 * sanitizers: the core never sends a malformed frame, counters stay
 * consistent, and a good frame after any garbage is still answered.
 *
 *   libFuzzer: make fuzz && ./build/fuzz_framer -max_total_time=60
 *   without clang: make fuzz-smoke (pseudo-random inputs, ASan/UBSan, gcc)
 */
#include <stdint.h>
#include <stdlib.h>
#include <string.h>

#include "../src/core/framer.h"
#include "../src/core/fw.h"
#include "../src/core/proto.h"
#include "../src/sim/hal_sim.h"

static uint32_t fz_now_us;

static uint32_t fz_clock(void)
{
    return fz_now_us;
}

static void fz_check_replies(void)
{
    static framer_t rx;
    static int init;
    if (!init) {
        framer_init(&rx);
        const uint8_t *p;
        uint8_t n;
        framer_push(&rx, 0, &p, &n);
        init = 1;
    }
    uint8_t buf[256];
    uint16_t k;
    while ((k = sim_tx_take(buf, sizeof buf)) > 0) {
        for (uint16_t i = 0; i < k; i++) {
            const uint8_t *p;
            uint8_t n;
            enum framer_result r = framer_push(&rx, buf[i], &p, &n);
            if (r != FRAMER_MORE && r != FRAMER_EMPTY && r != FRAMER_FRAME)
                abort(); /* the device sent a broken frame */
            if (r == FRAMER_FRAME && (p[0] < 0x80u || proto_body_len(p[0]) != (int8_t)(n - 2u)))
                abort(); /* a device->host message of the wrong type or size */
        }
    }
}

int LLVMFuzzerTestOneInput(const uint8_t *data, size_t size)
{
    static fw_t fw;
    fz_now_us = 0xFFFF0000u; /* close to the 32-bit wrap */
    sim_params_t p = {1u, 5000, 100u, 7u, 0};
    sim_init(&p, fz_clock);
    fw_init(&fw);
    for (size_t i = 0; i < size; i += 64) {
        size_t n = size - i < 64 ? size - i : 64;
        sim_rx_feed(data + i, (uint16_t)n, fz_now_us);
        fw_poll(&fw);
        fz_now_us += 700u + data[i] * 37u;
        fz_check_replies();
    }
    if (fw.n.rx_frames > size || fw.n.rx_errors > size + 1u)
        abort();
    /* after any input: a delimiter, then a good PING is answered */
    const uint8_t ping[] = {MSG_PING, 0x42, 1, 2, 3, 4};
    uint8_t wire[PROTO_WIRE_MAX + 1];
    wire[0] = 0;
    uint8_t len = proto_frame(ping, sizeof ping, wire + 1);
    uint32_t frames = fw.n.rx_frames;
    sim_rx_feed(wire, (uint16_t)(len + 1u), fz_now_us);
    fw_poll(&fw);
    fw_poll(&fw);
    if (fw.n.rx_frames != frames + 1u)
        abort();
    fz_check_replies();
    return 0;
}

#ifdef FUZZ_SMOKE
#include <stdio.h>

int main(int argc, char **argv)
{
    int runs = argc > 1 ? atoi(argv[1]) : 20000;
    uint32_t s = 0x9E3779B9u;
    static uint8_t buf[1024];
    for (int r = 0; r < runs; r++) {
        size_t n = (size_t)(r % 1024);
        for (size_t i = 0; i < n; i++) {
            s ^= s << 13;
            s ^= s >> 17;
            s ^= s << 5;
            /* mostly small values, often zeros: frames, not just noise */
            buf[i] = (uint8_t)((s & 3u) == 0 ? 0 : (s >> 8) % ((s & 4u) ? 16u : 256u));
        }
        LLVMFuzzerTestOneInput(buf, n);
    }
    printf("fuzz smoke: %d inputs, no failure\n", runs);
    return 0;
}
#endif
