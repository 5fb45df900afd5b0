/* test_codec.c - CRC-16/CCITT-FALSE check value, COBS round trips (zeros in
 * every position, pseudo-random payloads of every length), invalid COBS, and
 * framer resync after garbage, corruption and overruns. */
#include <string.h>

#include "../src/core/cobs.h"
#include "../src/core/crc16.h"
#include "../src/core/framer.h"
#include "../src/core/proto.h"
#include "check.h"
#include "tests.h"

static uint32_t rng_state = 12345u;

static uint8_t rnd(void)
{
    rng_state = rng_state * 1103515245u + 12345u;
    return (uint8_t)(rng_state >> 16);
}

static void test_crc(void)
{
    const uint8_t s[] = "123456789";
    CHECK_EQ(crc16_update(CRC16_INIT, s, 9), 0x29B1u);
    CHECK_EQ(crc16_update(crc16_update(CRC16_INIT, s, 4), s + 4, 5), 0x29B1u);
    CHECK_EQ(crc16_update(CRC16_INIT, s, 0), 0xFFFFu);
}

static int cobs_roundtrip(const uint8_t *in, uint8_t n)
{
    uint8_t enc[256], dec[256];
    uint8_t m = cobs_encode(in, n, enc);
    if (m != n + 1u || memchr(enc, 0, m))
        return 0;
    int16_t d = cobs_decode(enc, m, dec);
    return d == n && memcmp(in, dec, n) == 0;
}

static void test_cobs(void)
{
    uint8_t buf[PROTO_DECODED_MAX];
    for (uint8_t n = 1; n <= PROTO_DECODED_MAX; n++) {
        memset(buf, 0, n);
        CHECK(cobs_roundtrip(buf, n));
        for (uint8_t z = 0; z < n; z++) {
            for (uint8_t i = 0; i < n; i++)
                buf[i] = (uint8_t)(rnd() | 1u);
            buf[z] = 0;
            CHECK(cobs_roundtrip(buf, n));
        }
    }
    const uint8_t zero_inside[] = {0x03, 0x11, 0x00, 0x22};
    uint8_t out[8];
    CHECK(cobs_decode(zero_inside, 4, out) < 0);
    const uint8_t past_end[] = {0x05, 0x11, 0x22};
    CHECK(cobs_decode(past_end, 3, out) < 0);
}

static enum framer_result push_all(framer_t *f, const uint8_t *b, int n, int *frames)
{
    const uint8_t *p;
    uint8_t len;
    enum framer_result last = FRAMER_MORE;
    for (int i = 0; i < n; i++) {
        enum framer_result r = framer_push(f, b[i], &p, &len);
        if (r == FRAMER_FRAME)
            (*frames)++;
        if (r != FRAMER_MORE)
            last = r;
    }
    return last;
}

static void test_framer_resync(void)
{
    uint8_t payload[] = {MSG_PING, 7, 1, 2, 3, 4};
    uint8_t wire[PROTO_WIRE_MAX];
    uint8_t n = proto_frame(payload, sizeof payload, wire);
    framer_t f;
    framer_init(&f);
    int frames = 0;
    const uint8_t garbage[] = {0x55, 0xAA, 0x13};
    CHECK_EQ(push_all(&f, garbage, 3, &frames), FRAMER_MORE);
    CHECK_EQ(push_all(&f, wire, n, &frames), FRAMER_PARTIAL); /* garbage + frame: one partial */
    CHECK_EQ(push_all(&f, wire, n, &frames), FRAMER_FRAME);
    uint8_t bad[PROTO_WIRE_MAX];
    memcpy(bad, wire, n);
    bad[3] ^= 0x40;
    CHECK_EQ(push_all(&f, bad, n, &frames), FRAMER_BAD_CRC);
    CHECK_EQ(push_all(&f, wire, n, &frames), FRAMER_FRAME);
    uint8_t big[200];
    memset(big, 0x11, sizeof big);
    CHECK_EQ(push_all(&f, big, sizeof big, &frames), FRAMER_MORE);
    CHECK_EQ(push_all(&f, wire, n, &frames), FRAMER_OVERRUN); /* tail of the overrun frame */
    CHECK_EQ(push_all(&f, wire, n, &frames), FRAMER_FRAME);
    const uint8_t lone[] = {0, 0};
    CHECK_EQ(push_all(&f, lone, 2, &frames), FRAMER_EMPTY);
    CHECK_EQ(frames, 3);
    /* Truncated frame (bytes dropped) then a good one: one error, one frame. */
    CHECK(push_all(&f, wire + 3, n - 3, &frames) != FRAMER_FRAME);
    CHECK_EQ(push_all(&f, wire, n, &frames), FRAMER_FRAME);
}

void test_codec(void)
{
    test_crc();
    test_cobs();
    test_framer_resync();
}
