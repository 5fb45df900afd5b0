/* test_ack_mask.c - ACK_MASK (firmware 0.3), which replaces ACK: the pure
 * fired-frame mask function against hand-computed cases and a brute-force
 * model, then through the device: the masks and prev_t_us of pulses in turn
 * and queued, refused pulses (LATE, BAD_ARG, BUSY) and pulses cancelled
 * before their edge leave their bits clear, the safe state (STOP, host
 * timeout, polarity change) keeps the history, a reboot clears it, and an
 * ACK_MASK dropped on a full transmit buffer is resolved by the next one. */
#include <string.h>

#include "../src/core/fw_internal.h"
#include "../src/core/le.h"
#include "../src/core/proto.h"
#include "check.h"
#include "tests.h"

typedef struct ack_mask {
    uint32_t frame_id, t_us, prev_t_us, fired_before;
} ack_mask_t;

/* The next ACK_MASK reply after *from (updated), decoded; 0 if none. */
static int next_ack_mask(testdev_t *td, int *from, ack_mask_t *a)
{
    const reply_t *r = td_find(td, MSG_ACK_MASK, from);
    memset(a, 0, sizeof *a);
    if (!r)
        return 0;
    CHECK_EQ(r->body_len, BODY_ACK_MASK);
    a->frame_id = le_get_u32(r->body);
    a->t_us = le_get_u32(r->body + 4);
    a->prev_t_us = le_get_u32(r->body + 8);
    a->fired_before = le_get_u32(r->body + 12);
    return 1;
}

static void check_ack_mask(testdev_t *td, int *from, uint32_t frame_id, uint32_t t_us,
                           uint32_t prev_t_us, uint32_t fired_before)
{
    ack_mask_t a;
    CHECK(next_ack_mask(td, from, &a));
    CHECK_EQ(a.frame_id, frame_id);
    CHECK_EQ(a.t_us, t_us);
    CHECK_EQ(a.prev_t_us, prev_t_us);
    CHECK_EQ(a.fired_before, fired_before);
}

static void test_fired_mask_cases(void)
{
    CHECK_EQ(fw_fired_mask(0u, 0u, 0u, 5u), 0u);              /* first edge since boot */
    CHECK_EQ(fw_fired_mask(4u, 0xFFFFFFFFu, 0u, 5u), 0u);     /* no history: ignored */
    uint32_t m5 = fw_fired_mask(0u, 0u, 0u, 5u);
    uint32_t m6 = fw_fired_mask(5u, m5, 1u, 6u);
    uint32_t m7 = fw_fired_mask(6u, m6, 1u, 7u);
    CHECK_EQ(m6, 1u);
    CHECK_EQ(m7, 3u);
    uint32_t m10 = 0x5u; /* frame 10 after frames 9 and 7 */
    CHECK_EQ(fw_fired_mask(10u, m10, 1u, 13u), (m10 << 3) | 4u); /* gap: 11, 12 clear */
    CHECK_EQ(fw_fired_mask(10u, 1u, 1u, 41u), 0xC0000000u);      /* d = 31: 9 and 10 */
    CHECK_EQ(fw_fired_mask(10u, m10, 1u, 42u), 0x80000000u);     /* d = 32: only 10 */
    CHECK_EQ(fw_fired_mask(10u, m10, 1u, 43u), 0u);              /* d = 33 */
    CHECK_EQ(fw_fired_mask(10u, m10, 1u, 10u), 0u);              /* repeat */
    CHECK_EQ(fw_fired_mask(10u, m10, 1u, 9u), 0u);               /* frame ids went back */
    CHECK_EQ(fw_fired_mask(10u, m10, 1u, 10u + 0x80000000u), 0u);
    CHECK_EQ(fw_fired_mask(10u, m10, 1u, 10u - 0x80000000u), 0u);
    CHECK_EQ(fw_fired_mask(0xFFFFFFFFu, 1u, 1u, 0u), 3u);        /* ids wrap mod 2^32 */
    CHECK_EQ(fw_fired_mask(0xFFFFFFF0u, 0u, 1u, 0x10u), 0x80000000u);
    CHECK_EQ(fw_fired_mask(1u, 0xFFFFFFFFu, 1u, 2u), 0xFFFFFFFFu);
    CHECK_EQ(fw_fired_mask(1u, 0x80000000u, 1u, 2u), 1u);        /* frame 1 - 32 shifted out */
}

/* Increasing frame ids (steps 1..40, across the wrap): each mask must be
 * exactly "bit i set iff frame f-1-i fired", from a list of all fired ids. */
static void test_fired_mask_model(void)
{
    static uint32_t fired[2000];
    uint32_t s = 0x2545F491u, frame = 0xFFFFFF00u, mask = 0;
    int bad = 0;
    for (int n = 0; n < 2000; n++) {
        s ^= s << 13;
        s ^= s >> 17;
        s ^= s << 5;
        if (n)
            frame += (s & 7u) ? 1u + (s >> 8) % 3u : 1u + (s >> 8) % 40u;
        uint32_t want = 0;
        for (int k = 0; k < n; k++) {
            uint32_t i = frame - 1u - fired[k];
            if (i < 32u)
                want |= UINT32_C(1) << i;
        }
        mask = fw_fired_mask(n ? fired[n - 1] : 0u, mask, (uint8_t)(n != 0), frame);
        bad += mask != want;
        fired[n] = frame;
    }
    CHECK_EQ(bad, 0);
}

/* Frames 1, 2 and 4 one after another, then a queued burst across the
 * frame id wrap; every ACK_MASK's times against the pin's edges; no ACK. */
static void test_masks_of_pulses(void)
{
    testdev_t td;
    td_start(&td, 0u, -1);
    static const uint32_t frames[3] = {1u, 2u, 4u};
    for (int i = 0; i < 3; i++) {
        td_pulse(&td, frames[i], 500);
        td_run(&td, 3000, 10);
    }
    uint32_t t[16];
    uint8_t l[16];
    CHECK_EQ(td_edges(&td, t, l, 16), 6);
    int at = 0;
    check_ack_mask(&td, &at, 1u, t[0], 0u, 0u);
    check_ack_mask(&td, &at, 2u, t[2], t[0], 1u);
    check_ack_mask(&td, &at, 4u, t[4], t[2], 6u); /* bit 0 frame 3 (never sent), 1 frame 2, 2 frame 1 */
    for (uint32_t f = 0xFFFFFFFEu; f != 3u; f++)
        td_pulse(&td, f, 100); /* one active, four queued */
    td_run(&td, 3000, 10);
    CHECK_EQ(td_edges(&td, t, l, 16), 16);
    check_ack_mask(&td, &at, 0xFFFFFFFEu, t[6], 0u, 0u); /* back from 4: restarts */
    check_ack_mask(&td, &at, 0xFFFFFFFFu, t[8], t[6], 1u);
    check_ack_mask(&td, &at, 0u, t[10], t[8], 3u);
    check_ack_mask(&td, &at, 1u, t[12], t[10], 7u);
    check_ack_mask(&td, &at, 2u, t[14], t[12], 15u);
    CHECK_EQ(td_count(&td, MSG_ACK), 0); /* 0.3: ACK_MASK replaces ACK */
    CHECK_EQ(td_count(&td, MSG_ACK_MASK), 8);
    td_stop(&td);
}

/* Refused pulses (LATE, BAD_ARG, BUSY) produce no edge and no bit; each
 * refusal is followed by the latest ACK_MASK again (0.3.1). */
static void test_refused_pulses_stay_clear(void)
{
    testdev_t td;
    td_start(&td, 0u, -1);
    td_config(&td, 200, 0, 0, 10);
    td_run(&td, 100, 10);
    td_pulse_by(&td, 1u, td_clock_us + 5000u);
    td_run(&td, 2000, 10);
    td_pulse_by(&td, 2u, td_clock_us - 1u); /* LATE */
    td_pulse(&td, 3u, 5);                   /* BAD_ARG */
    td_run(&td, 2000, 10);
    td_pulse(&td, 4u, 0);
    td_run(&td, 2000, 10);
    for (uint32_t f = 10u; f <= 15u; f++)
        td_pulse(&td, f, 0); /* 15: BUSY */
    td_run(&td, 5000, 10);
    td_pulse(&td, 16u, 0);
    td_run(&td, 2000, 10);
    CHECK_EQ(td_count(&td, MSG_ERROR), 3);
    uint32_t t[32];
    uint8_t l[32];
    CHECK_EQ(td_edges(&td, t, l, 32), 16);
    int at = 0;
    check_ack_mask(&td, &at, 1u, t[0], 0u, 0u);
    check_ack_mask(&td, &at, 1u, t[0], 0u, 0u); /* again after the LATE */
    check_ack_mask(&td, &at, 1u, t[0], 0u, 0u); /* again after the BAD_ARG */
    check_ack_mask(&td, &at, 4u, t[2], t[0], 4u); /* frames 3, 2 refused: only frame 1 */
    check_ack_mask(&td, &at, 4u, t[2], t[0], 4u); /* again after the BUSY, before frame 10's edge */
    for (uint32_t f = 10u; f <= 14u; f++)
        CHECK(td_find(&td, MSG_ACK_MASK, &at) != 0);
    /* bit 0 frame 15 (BUSY) clear, bits 1-5 frames 14-10, bit 11 frame 4, bit 14 frame 1 */
    check_ack_mask(&td, &at, 16u, t[14], t[12], 0x3Eu | (1u << 11) | (1u << 14));
    td_stop(&td);
}

static void config_timeout(testdev_t *td, uint8_t pol, uint16_t timeout_ms)
{
    uint8_t b[BODY_CONFIG];
    le_put_u16(b, 500);
    b[2] = pol;
    b[3] = 0;
    b[4] = 10;
    le_put_u16(b + 5, 0);
    le_put_u16(b + 7, timeout_ms);
    td_send(td, MSG_CONFIG, b, BODY_CONFIG);
}

/* The safe state (STOP, host timeout, polarity change) keeps the history; a
 * pulse it cancels before its edge never enters it; a reboot clears it. */
static void test_history_survives_the_safe_state(void)
{
    testdev_t td;
    td_start(&td, 0u, -1);
    td_pulse(&td, 1u, 500);
    td_pulse(&td, 2u, 500); /* queued behind frame 1 */
    td_run(&td, 30, 1);     /* frame 1's edge (20 us after) has happened */
    td_send(&td, MSG_STOP, 0, 0);
    td_run(&td, 1000, 10);
    config_timeout(&td, 0, 100);
    td_run(&td, 100, 10);
    td_pulse(&td, 3u, 0);
    td_run(&td, 2000, 10);
    td_pulse(&td, 4u, 0);
    td_run(&td, 200000, 1000); /* host timeout */
    CHECK(fw_status(&td.fw) & STATUS_HOST_TIMEOUT);
    td_pulse(&td, 5u, 0);
    td_run(&td, 2000, 10);
    config_timeout(&td, 1, 0); /* polarity change: safe state */
    td_run(&td, 100, 10);
    td_pulse(&td, 6u, 0);
    td_run(&td, 2000, 10);
    uint32_t t[16];
    uint8_t l[16];
    /* 1 rise, STOP fall, 3, 4, 5 (rise, fall), idle high, 6 (fall, rise) */
    CHECK_EQ(td_edges(&td, t, l, 16), 11);
    int at = 0;
    check_ack_mask(&td, &at, 1u, t[0], 0u, 0u);
    check_ack_mask(&td, &at, 3u, t[2], t[0], 2u); /* frame 2 cancelled by STOP: clear */
    check_ack_mask(&td, &at, 4u, t[4], t[2], 5u);
    check_ack_mask(&td, &at, 5u, t[6], t[4], 11u); /* after the host timeout */
    check_ack_mask(&td, &at, 6u, t[9], t[6], 23u); /* after the polarity change */
    CHECK_EQ(td_count(&td, MSG_ACK_MASK), 5);
    fw_init(&td.fw); /* reboot: the default polarity, idle low (an edge) */
    static const uint8_t delimiter = 0;
    td_send_raw(&td, &delimiter, 1); /* a rebooted receiver waits for one */
    td_pulse(&td, 7u, 0);
    td_run(&td, 2000, 10);
    CHECK_EQ(td_edges(&td, t, l, 16), 14);
    check_ack_mask(&td, &at, 7u, t[12], 0u, 0u);
    td_stop(&td);
}

/* The point of ACK_MASK: an acknowledgement lost on the way (here dropped
 * on a full transmit buffer, with 14 bytes free: an ACK would have fitted) is
 * resolved by the next one. */
static void test_lost_ack_mask_resolved_by_the_next(void)
{
    testdev_t td;
    td_start(&td, 0u, -1);
    td_run(&td, 10, 10); /* the boot HEARTBEAT out of the way */
    uint8_t token[4] = {7, 7, 7, 7};
    for (int batch = 0; batch < 2; batch++) { /* 113 PONGs of 18 bytes fill the 2048-byte ring */
        for (int i = 0; i < 60; i++)
            td_send(&td, MSG_PING, token, 4);
        for (int i = 0; i < 20; i++)
            fw_poll(&td.fw);
    }
    uint16_t dropped = td.fw.n.tx_dropped;
    CHECK(dropped > 0u);
    td_pulse(&td, 1u, 100);
    for (int i = 0; i < 20; i++) {
        td_clock_us += 10;
        fw_poll(&td.fw);
    }
    CHECK_EQ(td.fw.n.pulses, 1u);
    CHECK_EQ(td.fw.n.tx_dropped, dropped + 1u); /* frame 1's ACK_MASK */
    td_run(&td, 1000, 100);
    CHECK_EQ(td_count(&td, MSG_ACK_MASK), 0);
    td_pulse(&td, 2u, 100);
    td_run(&td, 1000, 10);
    uint32_t t[8];
    uint8_t l[8];
    CHECK_EQ(td_edges(&td, t, l, 8), 4);
    int at = 0;
    check_ack_mask(&td, &at, 2u, t[2], t[0], 1u); /* frame 1 fired, at t[0] */
    td_stop(&td);
}

void test_ack_mask(void)
{
    test_fired_mask_cases();
    test_fired_mask_model();
    test_masks_of_pulses();
    test_refused_pulses_stay_clear();
    test_history_survives_the_safe_state();
    test_lost_ack_mask_resolved_by_the_next();
}
