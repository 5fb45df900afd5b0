/* test_ack_repeat.c - the ACK_MASK repeats (firmware 0.3.0, 0.3.1):
 * right after a HEARTBEAT the device sends its latest ACK_MASK again (same
 * body, next seq) when the history is valid and a PULSE / PULSE_BY arrived
 * since the previous HEARTBEAT, and (0.3.1) right after each refusal, so an
 * ACK_MASK lost in a run of refused pulses is still settled. Idle: no
 * repeat; nothing fired since boot: no repeat; a repeat never changes the
 * history. */
#include <string.h>

#include "../src/core/le.h"
#include "../src/core/proto.h"
#include "check.h"
#include "tests.h"

/* CONFIG: width 500 us, active high, no barcode, heartbeat_ms, no host timeout. */
static void config_heartbeat(testdev_t *td, uint16_t heartbeat_ms)
{
    uint8_t b[BODY_CONFIG];
    le_put_u16(b, 500);
    b[2] = 0;
    b[3] = 0;
    b[4] = 10;
    le_put_u16(b + 5, heartbeat_ms);
    le_put_u16(b + 7, 0);
    td_send(td, MSG_CONFIG, b, BODY_CONFIG);
}

/* Boot (the boot HEARTBEAT out of the way), then heartbeats every 100 ms. */
static void start_100ms(testdev_t *td)
{
    td_start(td, 0u, -1);
    td_run(td, 10, 10);
    config_heartbeat(td, 100);
    td_run(td, 10, 10);
}

/* The body of the last ACK_MASK received so far. */
static void last_ack_mask(testdev_t *td, uint8_t *body)
{
    memset(body, 0, BODY_ACK_MASK);
    for (int i = td->nreplies - 1; i >= 0; i--) {
        if (td->replies[i].type == MSG_ACK_MASK) {
            memcpy(body, td->replies[i].body, BODY_ACK_MASK);
            return;
        }
    }
    CHECK(0); /* no ACK_MASK at all */
}

/* The next HEARTBEAT after *at; returns the reply just after it (NULL if
 * none), *at then indexes the reply after that one. */
static const reply_t *after_heartbeat(testdev_t *td, int *at)
{
    const reply_t *hb = td_find(td, MSG_HEARTBEAT, at);
    CHECK(hb != 0);
    if (!hb || *at >= td->nreplies)
        return 0;
    const reply_t *r = &td->replies[(*at)++];
    CHECK_EQ(r->seq, (uint8_t)(hb->seq + 1u));
    return r;
}

/* The next HEARTBEAT is followed by an ACK_MASK with exactly this body. */
static void check_repeat(testdev_t *td, int *at, const uint8_t *body)
{
    const reply_t *r = after_heartbeat(td, at);
    CHECK(r != 0 && r->type == MSG_ACK_MASK);
    CHECK(r != 0 && r->body_len == BODY_ACK_MASK && memcmp(r->body, body, BODY_ACK_MASK) == 0);
}

/* The next HEARTBEAT is followed by no ACK_MASK. */
static void check_no_repeat(testdev_t *td, int *at)
{
    const reply_t *r = after_heartbeat(td, at);
    CHECK(r == 0 || r->type != MSG_ACK_MASK);
}

/* (a) pulses flowing: the HEARTBEAT is followed by the last ACK_MASK again;
 * (b) no pulse since the previous HEARTBEAT: no repeat; a new edge in the
 * next period: its ACK_MASK is the one repeated, its history untouched. */
static void test_repeat_while_pulses_flow(void)
{
    testdev_t td;
    start_100ms(&td);
    for (uint32_t f = 1u; f <= 3u; f++) {
        td_pulse(&td, f, 0);
        td_run(&td, 2000, 10);
    }
    uint8_t last[BODY_ACK_MASK];
    last_ack_mask(&td, last);
    CHECK_EQ(le_get_u32(last), 3u);
    CHECK_EQ(le_get_u32(last + 12), 3u); /* frames 2 and 1 */
    td_run(&td, 100000, 1000); /* HEARTBEAT at 100 ms */
    int at = 1;                /* past the boot HEARTBEAT */
    check_repeat(&td, &at, last);
    CHECK_EQ(td_count(&td, MSG_ACK_MASK), 4);
    td_run(&td, 100000, 1000); /* 200 ms: no pulse since 100 ms */
    check_no_repeat(&td, &at);
    CHECK_EQ(td_count(&td, MSG_ACK_MASK), 4);
    td_pulse(&td, 4u, 0);
    td_run(&td, 100000, 1000); /* 300 ms */
    uint32_t t[16];
    uint8_t l[16];
    CHECK_EQ(td_edges(&td, t, l, 16), 8);
    last_ack_mask(&td, last);
    CHECK_EQ(le_get_u32(last), 4u);
    CHECK_EQ(le_get_u32(last + 8), t[4]);  /* prev_t_us: frame 3's edge */
    CHECK_EQ(le_get_u32(last + 12), 7u);   /* frames 3, 2, 1: the repeat left the history */
    check_repeat(&td, &at, last);
    CHECK_EQ(td_count(&td, MSG_ACK_MASK), 6);
    td_stop(&td);
}

/* (c) after fired pulses, only refused ones (PULSE_BY past its deadline:
 * ERROR LATE): each ERROR and each HEARTBEAT is followed by the last fired
 * pulse's ACK_MASK; the next fired pulse's history still holds frames 1 and
 * 2 only. */
static void test_repeat_through_refused_pulses(void)
{
    testdev_t td;
    start_100ms(&td);
    td_pulse(&td, 1u, 0);
    td_run(&td, 2000, 10);
    td_pulse(&td, 2u, 0);
    td_run(&td, 2000, 10);
    uint8_t last[BODY_ACK_MASK];
    last_ack_mask(&td, last);
    CHECK_EQ(le_get_u32(last), 2u);
    CHECK_EQ(le_get_u32(last + 12), 1u);
    for (uint32_t f = 3u; f <= 32u; f++) { /* 30 LATE over 300 ms: 3 HEARTBEATs */
        td_pulse_by(&td, f, td_clock_us - 1u);
        td_run(&td, 10000, 1000);
    }
    CHECK_EQ(td_count(&td, MSG_ERROR), 30);
    CHECK_EQ(td.fw.n.pulses_late, 30u);
    int errors = 0;
    for (int i = 0; i + 1 < td.nreplies; i++) {
        if (td.replies[i].type != MSG_ERROR)
            continue;
        const reply_t *r = &td.replies[i + 1];
        CHECK(r->type == MSG_ACK_MASK && r->seq == (uint8_t)(td.replies[i].seq + 1u));
        CHECK(r->body_len == BODY_ACK_MASK && memcmp(r->body, last, BODY_ACK_MASK) == 0);
        errors++;
    }
    CHECK_EQ(errors, 30);
    int at = 1;
    for (int k = 0; k < 3; k++)
        check_repeat(&td, &at, last);
    CHECK_EQ(td_count(&td, MSG_HEARTBEAT), 4);
    CHECK_EQ(td_count(&td, MSG_ACK_MASK), 35);
    td_pulse(&td, 33u, 0);
    td_run(&td, 2000, 10);
    uint32_t t[8];
    uint8_t l[8];
    CHECK_EQ(td_edges(&td, t, l, 8), 6);
    last_ack_mask(&td, last);
    CHECK_EQ(le_get_u32(last), 33u);
    CHECK_EQ(le_get_u32(last + 8), t[2]);                    /* frame 2's edge */
    CHECK_EQ(le_get_u32(last + 12), 0xC0000000u);            /* bits 30, 31: frames 2, 1 */
    td_stop(&td);
}

/* (d) nothing fired since boot (refused pulses, one cancelled before its
 * edge by STOP): no repeat at any HEARTBEAT. */
static void test_no_repeat_before_first_edge(void)
{
    testdev_t td;
    start_100ms(&td);
    td_pulse(&td, 1u, 0);
    td_send(&td, MSG_STOP, 0, 0); /* in the same poll: cancelled in its 20 us lead */
    td_run(&td, 1000, 10);
    for (uint32_t f = 2u; f <= 21u; f++) {
        td_pulse_by(&td, f, td_clock_us - 1u);
        td_pulse(&td, f + 100u, 5); /* BAD_ARG */
        td_run(&td, 10000, 1000);
    }
    CHECK_EQ(td.fw.hist_valid, 0u);
    CHECK_EQ(td.fw.n.pulses, 0u);
    CHECK_EQ(td_count(&td, MSG_HEARTBEAT), 3);
    int at = 1;
    check_no_repeat(&td, &at);
    check_no_repeat(&td, &at);
    CHECK_EQ(td_count(&td, MSG_ACK_MASK), 0);
    td_stop(&td);
}

void test_ack_repeat(void)
{
    test_repeat_while_pulses_flow();
    test_repeat_through_refused_pulses();
    test_no_repeat_before_first_edge();
}
