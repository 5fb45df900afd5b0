/* test_output.c - the sync output on the simulated board: PULSE timing and
 * ACK_MASK times against the pin edges, default width, range checks, the queue
 * (4 behind the active one, 10 us gaps, BUSY), polarity, barcodes, the
 * simulated display's photodiode events, and the 32-bit clock wrap. */
#include <string.h>

#include "../src/core/barcode.h"
#include "../src/core/le.h"
#include "../src/core/proto.h"
#include "../src/sim/hal_sim.h"
#include "check.h"
#include "tests.h"

static void test_pulse_timing(uint32_t boot_us)
{
    testdev_t td;
    td_start(&td, boot_us, -1);
    td_pulse(&td, 77, 1000);
    td_run(&td, 3000, 7);
    int at = 0;
    const reply_t *ack = td_find(&td, MSG_ACK_MASK, &at);
    CHECK(ack != 0);
    uint32_t t[8];
    uint8_t l[8];
    int n = td_edges(&td, t, l, 8);
    CHECK_EQ(n, 2);
    if (ack && n == 2) {
        CHECK_EQ(le_get_u32(ack->body), 77u);
        CHECK_EQ(ack->body_len, BODY_ACK_MASK);
        CHECK_EQ(le_get_u32(ack->body + 4), t[0]);  /* ACK_MASK time = leading edge */
        CHECK_EQ(le_get_u32(ack->body + 8), 0u);    /* prev_t_us: nothing fired before */
        CHECK_EQ(le_get_u32(ack->body + 12), 0u);   /* fired_before */
        CHECK_EQ(t[0] - boot_us, 20u);              /* lead after the PULSE is handled */
        CHECK_EQ(t[1] - t[0], 1000u);               /* width */
        CHECK(l[0] == 1 && l[1] == 0);
    }
    CHECK_EQ(td.fw.n.pulses, 1u);
    CHECK_EQ(td_count(&td, MSG_ACK), 0); /* firmware 0.3 sends ACK_MASK only */
    td_stop(&td);
}

static void test_default_width_and_range(void)
{
    testdev_t td;
    td_start(&td, 0u, -1);
    td_pulse(&td, 1, 0); /* configured width, default 1000 us */
    td_run(&td, 5000, 50);
    td_pulse(&td, 2, 9);
    td_run(&td, 200000, 1000);
    td_pulse(&td, 3, 60001);
    td_run(&td, 200000, 1000);
    uint32_t t[8];
    uint8_t l[8];
    CHECK_EQ(td_edges(&td, t, l, 8), 2);
    CHECK_EQ(t[1] - t[0], 1000u);
    CHECK_EQ(td_count(&td, MSG_ACK_MASK), 3); /* frame 1's, then again after each refusal (0.3.1) */
    int at = 0;
    const reply_t *e1 = td_find(&td, MSG_ERROR, &at);
    const reply_t *e2 = td_find(&td, MSG_ERROR, &at);
    CHECK(e1 && e1->body[0] == ERR_BAD_ARG && e1->body[1] == MSG_PULSE && e1->body[2] == 1);
    CHECK(e2 && e2->body[0] == ERR_BAD_ARG && e2->body[2] == 2);
    td_stop(&td);
}

static void test_queue_and_busy(void)
{
    testdev_t td;
    td_start(&td, 0u, -1);
    for (uint32_t i = 0; i < 6; i++)
        td_pulse(&td, 100 + i, 500);
    td_run(&td, 10000, 13);
    CHECK_EQ(td_count(&td, MSG_ACK_MASK), 5); /* one active + four queued */
    int at = 0;
    const reply_t *e = td_find(&td, MSG_ERROR, &at);
    CHECK(e && e->body[0] == ERR_BUSY && e->body[1] == MSG_PULSE && e->body[2] == 5);
    uint32_t t[16];
    uint8_t l[16];
    CHECK_EQ(td_edges(&td, t, l, 16), 10);
    at = 0;
    for (int i = 0; i < 5; i++) {
        const reply_t *a = td_find(&td, MSG_ACK_MASK, &at);
        CHECK(a && le_get_u32(a->body + 4) == t[2 * i]);
        CHECK_EQ(t[2 * i + 1] - t[2 * i], 500u);
        if (i)
            CHECK_EQ(t[2 * i] - t[2 * i - 1], 10u); /* queued: 10 us after the previous */
    }
    CHECK_EQ(td.fw.n.pulses, 5u);
    td_stop(&td);
}

static void test_polarity(void)
{
    testdev_t td;
    td_start(&td, 0u, -1);
    CHECK_EQ(sim_pin_level(), 0u);
    td_config(&td, 200, 1, 0, 10);
    td_run(&td, 100, 10);
    CHECK_EQ(sim_pin_level(), 1u); /* active low: idle high */
    td_pulse(&td, 5, 0);
    td_run(&td, 50, 5);
    CHECK_EQ(sim_pin_level(), 0u);
    td_run(&td, 300, 5);
    CHECK_EQ(sim_pin_level(), 1u);
    uint32_t t[8];
    uint8_t l[8];
    int n = td_edges(&td, t, l, 8);
    CHECK_EQ(n, 3);
    CHECK(n == 3 && l[0] == 1 && l[1] == 0 && l[2] == 1 && t[2] - t[1] == 200u);
    td_stop(&td);
}

static void test_barcode(void)
{
    testdev_t td;
    td_start(&td, 0u, -1);
    td_config(&td, 100, 0, 1, 1); /* barcode every 1 s, 1 ms bits */
    td_run(&td, 1000, 100);
    for (uint32_t i = 0; i < 5; i++) {
        td_pulse(&td, i, 0);
        td_run(&td, 8000, 100);
    }
    td_run(&td, 961000, 100); /* the barcode starts at 1 s; a pulse during it queues */
    td_pulse(&td, 99, 0);
    td_run(&td, 100000, 100);
    uint32_t t[64];
    uint8_t l[64];
    int n = td_edges(&td, t, l, 64);
    /* 5 pulses (10 edges), barcode of 5 = 0b101: start run, bit 0, bit 2 (6 edges), then pulse 99 */
    CHECK_EQ(n, 18);
    if (n == 18) {
        uint32_t t0 = t[10];
        CHECK_EQ(t[11] - t0, 2000u);
        CHECK_EQ(t[12] - t0, 3000u);
        CHECK_EQ(t[13] - t0, 4000u);
        CHECK_EQ(t[14] - t0, 5000u);
        CHECK_EQ(t[15] - t0, 6000u);
        CHECK(t[16] - t0 >= 35000u); /* queued pulse waits for the full 35-bit train */
    }
    CHECK_EQ(td_count(&td, MSG_ACK_MASK), 6);
    uint8_t start[BARCODE_MAX_RUNS], len[BARCODE_MAX_RUNS];
    CHECK_EQ(barcode_runs(0xAAAAAAAAu, start, len), 17u);
    CHECK_EQ(barcode_runs(0xFFFFFFFFu, start, len), 2u);
    CHECK(start[1] == 3 && len[1] == 32);
    td_stop(&td);
}

static void test_photodiode(void)
{
    testdev_t td;
    td_start(&td, 0u, 8000);
    for (uint32_t i = 0; i < 3; i++) {
        td_pulse(&td, i, 1000);
        td_run(&td, 8333, 100);
    }
    td_run(&td, 20000, 100);
    uint32_t t[8];
    uint8_t l[8];
    CHECK_EQ(td_edges(&td, t, l, 8), 6);
    int at = 0;
    for (uint32_t i = 0; i < 3; i++) {
        const reply_t *pd = td_find(&td, MSG_PHOTODIODE, &at);
        CHECK(pd != 0);
        if (pd) {
            CHECK_EQ(pd->body[0], (i % 2) == 0 ? 1u : 0u); /* the patch toggles per frame */
            CHECK_EQ(le_get_u32(pd->body + 1), t[2 * i] + 8000u);
            CHECK_EQ(le_get_u32(pd->body + 5), i + 1u);
        }
    }
    td_stop(&td);
}

/* PULSE_BY: emitted when its edge can start by the deadline (configured width),
 * refused with ERROR LATE (no edge) when not, and NOT_CONFIGURED before a
 * CONFIG; every refusal gets its own ERROR (no rate limit). */
static void test_pulse_by_deadline(void)
{
    testdev_t td;
    td_start(&td, 0xFFFFFF00u, -1); /* deadlines across the 32-bit wrap */
    td_pulse_by(&td, 1, td_clock_us + 5000u);
    td_run(&td, 2000, 10);
    int at = 0;
    const reply_t *e = td_find(&td, MSG_ERROR, &at);
    CHECK(e && e->body[0] == ERR_NOT_CONFIGURED && e->body[1] == MSG_PULSE_BY && e->body[2] == 0);
    td_config(&td, 400, 0, 0, 10);
    td_run(&td, 100, 10);
    td_pulse_by(&td, 2, td_clock_us + 5000u); /* on time */
    td_run(&td, 2000, 10);
    td_pulse_by(&td, 3, td_clock_us - 1u);    /* already past */
    td_pulse_by(&td, 4, td_clock_us + 10u);   /* cannot start within 10 us (20 us lead) */
    td_run(&td, 2000, 10);
    at = 0;
    const reply_t *ack = td_find(&td, MSG_ACK_MASK, &at);
    CHECK(ack && le_get_u32(ack->body) == 2u);
    CHECK_EQ(td_count(&td, MSG_ACK_MASK), 3); /* frame 2's, then again after each LATE (0.3.1) */
    for (int k = 0; k < 2; k++) {
        const reply_t *again = td_find(&td, MSG_ACK_MASK, &at);
        CHECK(again && ack && memcmp(again->body, ack->body, BODY_ACK_MASK) == 0);
    }
    uint32_t t[8];
    uint8_t l[8];
    CHECK_EQ(td_edges(&td, t, l, 8), 2);
    if (ack)
        CHECK_EQ(le_get_u32(ack->body + 4), t[0]);
    CHECK_EQ(t[1] - t[0], 400u); /* the configured width */
    at = 0;
    td_find(&td, MSG_ERROR, &at); /* NOT_CONFIGURED above */
    const reply_t *late1 = td_find(&td, MSG_ERROR, &at);
    const reply_t *late2 = td_find(&td, MSG_ERROR, &at);
    CHECK(late1 && late1->body[0] == ERR_LATE && late1->body[2] == 3);
    CHECK(late2 && late2->body[0] == ERR_LATE && late2->body[2] == 4); /* 0 us apart: not rate limited */
    CHECK_EQ(td.fw.n.pulses_late, 2u);
    CHECK_EQ(td.fw.n.pulses, 1u);
    td_stop(&td);
}

static void test_busy_refusals_are_not_rate_limited(void)
{
    testdev_t td;
    td_start(&td, 0u, -1);
    for (uint32_t i = 0; i < 8; i++)
        td_pulse(&td, 200 + i, 5000);
    td_run(&td, 1000, 10);
    CHECK_EQ(td_count(&td, MSG_ACK_MASK), 1); /* the active pulse's edge happened; four are queued */
    CHECK_EQ(td_count(&td, MSG_ERROR), 3); /* frames 205, 206, 207: each its own BUSY */
    CHECK_EQ(td.fw.n.errors_suppressed, 0u);
    td_run(&td, 30000, 10);
    CHECK_EQ(td_count(&td, MSG_ACK_MASK), 5); /* each ACK_MASK once its leading edge happened */
    td_stop(&td);
}

/* The ACK_MASK (the ACK before 0.3) follows its leading edge (firmware
 * 0.2.1): none before the edge, and none for a pulse the safe state cancels
 * first (STOP here; a host timeout or a reset likewise), so every ACK_MASK
 * names an edge that happened. */
static void test_ack_follows_its_edge(void)
{
    testdev_t td;
    td_start(&td, 0u, -1);
    td_pulse(&td, 1, 500);
    td_pulse(&td, 2, 500); /* queued: 10 us after the first ends */
    td_run(&td, 10, 1);      /* the first edge is 20 us after the PULSE */
    CHECK_EQ(td_count(&td, MSG_ACK_MASK), 0);
    td_run(&td, 20, 1);
    CHECK_EQ(td_count(&td, MSG_ACK_MASK), 1);
    td_send(&td, MSG_STOP, 0, 0); /* before the second pulse's leading edge */
    td_run(&td, 2000, 10);
    CHECK_EQ(td_count(&td, MSG_ACK_MASK), 1);
    int at = 0;
    const reply_t *ack = td_find(&td, MSG_ACK_MASK, &at);
    uint32_t t[8];
    uint8_t l[8];
    CHECK_EQ(td_edges(&td, t, l, 8), 2); /* the first's leading edge, the STOP's fall */
    if (ack)
        CHECK(le_get_u32(ack->body) == 1u && le_get_u32(ack->body + 4) == t[0]);
    CHECK_EQ(td.fw.n.pulses, 1u);
    td_stop(&td);
}

void test_output(void)
{
    test_pulse_by_deadline();
    test_busy_refusals_are_not_rate_limited();
    test_ack_follows_its_edge();
    test_pulse_timing(0u);
    test_pulse_timing(0xFFFFFF00u); /* the pulse straddles the 32-bit wrap */
    test_default_width_and_range();
    test_queue_and_busy();
    test_polarity();
    test_barcode();
    test_photodiode();
}
