/* hal_sim.c - the simulated board (see hal_sim.h). Static buffers only. */
#include "hal_sim.h"

#include "../hal.h"

typedef struct sim_edge {
    uint32_t t_us;
    uint8_t active;
} sim_edge_t;

typedef struct sim_pd_event {
    uint32_t t_us;
    uint8_t rising;
    uint32_t count;
} sim_pd_event_t;

static struct {
    sim_params_t p;
    sim_clock_fn clock;
    uint8_t active_low;
    uint8_t level;                   /* logical: 1 active */
    sim_edge_t out[HAL_OUT_DEPTH];
    uint8_t out_head, out_count;
    uint32_t out_done;
    sim_pd_event_t pd_pending[SIM_PD_RING]; /* display edges not yet due, in time order */
    uint8_t pd_pending_head, pd_pending_count;
    sim_pd_event_t pd_captured[SIM_PD_RING];
    uint8_t pd_cap_head, pd_cap_count;
    uint32_t pd_count;
    uint8_t pd_level;
    uint8_t display_state;
    uint8_t rx[SIM_RX_RING];
    uint32_t rx_t[SIM_RX_RING];
    uint16_t rx_head, rx_count;
    uint8_t rx_overrun;
    uint8_t tx[SIM_TX_RING];
    uint16_t tx_head, tx_count;
    uint32_t rng;
} S;

static int32_t tdiff(uint32_t a, uint32_t b)
{
    return (int32_t)(a - b);
}

void sim_init(const sim_params_t *params, sim_clock_fn clock)
{
    sim_params_t p = *params;
    S.p = p;
    S.clock = clock;
    S.active_low = 0;
    S.level = 0;
    S.out_head = S.out_count = 0;
    S.out_done = 0;
    S.pd_pending_head = S.pd_pending_count = 0;
    S.pd_cap_head = S.pd_cap_count = 0;
    S.pd_count = 0;
    S.pd_level = 0;
    S.display_state = 0;
    S.rx_head = S.rx_count = 0;
    S.rx_overrun = 0;
    S.tx_head = S.tx_count = 0;
    S.rng = p.seed * 2654435761u + 1u;
}

static uint32_t sim_rand(void)
{
    S.rng ^= S.rng << 13;
    S.rng ^= S.rng >> 17;
    S.rng ^= S.rng << 5;
    return S.rng;
}

static void sim_log_edge(uint32_t t_us)
{
    if (S.p.edge_log) {
        fprintf(S.p.edge_log, "%lu,%u\n", (unsigned long)t_us, (unsigned)(S.level ^ S.active_low));
        fflush(S.p.edge_log);
    }
}

static void sim_pd_schedule(uint8_t rising, uint32_t t_us)
{
    if (S.pd_pending_count >= SIM_PD_RING)
        return; /* display edges far in the future beyond the ring: dropped */
    uint8_t i = (uint8_t)((S.pd_pending_head + S.pd_pending_count) % SIM_PD_RING);
    S.pd_pending[i].t_us = t_us;
    S.pd_pending[i].rising = rising;
    S.pd_pending_count++;
}

/* The simulated display: every active edge of the sync output presents a
 * frame whose photodiode patch toggles, seen after the display latency. */
static void sim_display_frame(uint32_t t_us)
{
    if (S.p.pd_latency_us < 0)
        return;
    uint32_t jitter = S.p.pd_jitter_us ? sim_rand() % (S.p.pd_jitter_us + 1u) : 0u;
    S.display_state ^= 1u;
    sim_pd_schedule(S.display_state, t_us + (uint32_t)S.p.pd_latency_us + jitter);
}

static void sim_pd_capture(uint8_t rising, uint32_t t_us)
{
    S.pd_count++;
    S.pd_level = rising;
    if (S.pd_cap_count >= SIM_PD_RING)
        return; /* missed by the device; the count still says so */
    uint8_t i = (uint8_t)((S.pd_cap_head + S.pd_cap_count) % SIM_PD_RING);
    S.pd_captured[i].t_us = t_us;
    S.pd_captured[i].rising = rising;
    S.pd_captured[i].count = S.pd_count;
    S.pd_cap_count++;
}

static uint8_t sim_next_edge_due(uint32_t now)
{
    return S.out_count && tdiff(now, S.out[S.out_head].t_us) >= 0;
}

static uint8_t sim_next_pd_due(uint32_t now)
{
    return S.pd_pending_count && tdiff(now, S.pd_pending[S.pd_pending_head].t_us) >= 0;
}

void sim_service(void)
{
    uint32_t now = S.clock();
    while (sim_next_edge_due(now) || sim_next_pd_due(now)) {
        uint8_t edge_first = sim_next_edge_due(now)
            && (!sim_next_pd_due(now)
                || tdiff(S.pd_pending[S.pd_pending_head].t_us, S.out[S.out_head].t_us) >= 0);
        if (edge_first) {
            sim_edge_t e = S.out[S.out_head];
            S.out_head = (uint8_t)((S.out_head + 1u) % HAL_OUT_DEPTH);
            S.out_count--;
            S.out_done++;
            if (e.active != S.level) {
                S.level = e.active;
                sim_log_edge(e.t_us);
                if (e.active)
                    sim_display_frame(e.t_us);
            }
        } else {
            sim_pd_event_t ev = S.pd_pending[S.pd_pending_head];
            S.pd_pending_head = (uint8_t)((S.pd_pending_head + 1u) % SIM_PD_RING);
            S.pd_pending_count--;
            if (ev.rising != S.pd_level)
                sim_pd_capture(ev.rising, ev.t_us);
        }
    }
}

uint8_t sim_next_event_us(uint32_t *t_us)
{
    uint8_t have = 0;
    if (S.out_count) {
        *t_us = S.out[S.out_head].t_us;
        have = 1;
    }
    if (S.pd_pending_count) {
        uint32_t t = S.pd_pending[S.pd_pending_head].t_us;
        if (!have || tdiff(t, *t_us) < 0)
            *t_us = t;
        have = 1;
    }
    return have;
}

uint16_t sim_rx_feed(const uint8_t *bytes, uint16_t n, uint32_t t_us)
{
    uint16_t k = 0;
    for (; k < n && S.rx_count < SIM_RX_RING; k++) {
        uint16_t i = (uint16_t)((S.rx_head + S.rx_count) % SIM_RX_RING);
        S.rx[i] = bytes[k];
        S.rx_t[i] = t_us;
        S.rx_count++;
    }
    if (k < n)
        S.rx_overrun = 1;
    return k;
}

uint16_t sim_tx_take(uint8_t *out, uint16_t max)
{
    uint16_t k = 0;
    for (; k < max && S.tx_count; k++) {
        out[k] = S.tx[S.tx_head];
        S.tx_head = (uint16_t)((S.tx_head + 1u) % SIM_TX_RING);
        S.tx_count--;
    }
    return k;
}

void sim_tx_unget(uint16_t n)
{
    S.tx_head = (uint16_t)((S.tx_head + SIM_TX_RING - n) % SIM_TX_RING);
    S.tx_count = (uint16_t)(S.tx_count + n);
}

void sim_pd_inject(uint8_t rising, uint32_t t_us)
{
    sim_pd_schedule(rising, t_us);
}

uint8_t sim_pin_level(void)
{
    sim_service();
    return (uint8_t)(S.level ^ S.active_low);
}

/* ---- hal.h ---------------------------------------------------------- */

uint32_t hal_now_us(void)
{
    return S.clock();
}

uint32_t hal_out_lead_us(void)
{
    return 20u;
}

uint8_t hal_out_free(void)
{
    sim_service();
    return (uint8_t)(HAL_OUT_DEPTH - S.out_count);
}

uint32_t hal_out_push(uint32_t t_us, uint8_t active)
{
    sim_service();
    if (S.out_count >= HAL_OUT_DEPTH)
        return t_us;
    uint32_t earliest = S.clock() + 1u;
    if (!S.out_count && tdiff(t_us, earliest) < 0)
        t_us = earliest; /* too late for this one: the next tick */
    uint8_t i = (uint8_t)((S.out_head + S.out_count) % HAL_OUT_DEPTH);
    S.out[i].t_us = t_us;
    S.out[i].active = active ? 1u : 0u;
    S.out_count++;
    return t_us;
}

uint32_t hal_out_done(void)
{
    sim_service();
    return S.out_done;
}

uint32_t hal_out_safe(uint8_t active_low)
{
    sim_service();
    S.out_count = 0;
    uint8_t old_physical = (uint8_t)(S.level ^ S.active_low);
    S.level = 0;
    S.active_low = active_low ? 1u : 0u;
    if ((uint8_t)(S.level ^ S.active_low) != old_physical)
        sim_log_edge(S.clock());
    return S.out_done;
}

uint8_t hal_pd_pop(uint8_t *rising, uint32_t *t_us, uint32_t *count)
{
    sim_service();
    if (!S.pd_cap_count)
        return 0;
    sim_pd_event_t ev = S.pd_captured[S.pd_cap_head];
    S.pd_cap_head = (uint8_t)((S.pd_cap_head + 1u) % SIM_PD_RING);
    S.pd_cap_count--;
    *rising = ev.rising;
    *t_us = ev.t_us;
    *count = ev.count;
    return 1;
}

uint8_t hal_rx_pop(uint8_t *byte, uint32_t *t_us)
{
    if (!S.rx_count)
        return 0;
    *byte = S.rx[S.rx_head];
    *t_us = S.rx_t[S.rx_head];
    S.rx_head = (uint16_t)((S.rx_head + 1u) % SIM_RX_RING);
    S.rx_count--;
    return 1;
}

uint8_t hal_rx_overrun(void)
{
    uint8_t o = S.rx_overrun;
    S.rx_overrun = 0;
    return o;
}

uint8_t hal_tx_write(const uint8_t *bytes, uint8_t n)
{
    if ((uint16_t)(SIM_TX_RING - S.tx_count) < n)
        return 0;
    for (uint8_t k = 0; k < n; k++) {
        S.tx[(S.tx_head + S.tx_count) % SIM_TX_RING] = bytes[k];
        S.tx_count++;
    }
    return 1;
}

uint32_t hal_device_id(void)
{
    return S.p.device_id;
}

uint32_t hal_cpu_hz(void)
{
    return 0u; /* no CPU clock: a simulated board */
}
