/* testdev.c - drives the core on the simulated board with a hand-set clock,
 * like a host would through the UART, and decodes the device's replies with
 * the same framer the device uses. */
#include <string.h>

#include "../src/core/framer.h"
#include "../src/core/le.h"
#include "../src/core/proto.h"
#include "../src/sim/hal_sim.h"
#include "check.h"
#include "tests.h"

uint32_t td_clock_us;

static uint32_t td_clock(void)
{
    return td_clock_us;
}

static framer_t td_rx;

void td_start(testdev_t *td, uint32_t boot_us, int32_t pd_latency_us)
{
    memset(td, 0, sizeof *td);
    td->edges = tmpfile();
    td_clock_us = boot_us;
    sim_params_t p = {0x12345678u, pd_latency_us, 0u, 1u, td->edges};
    sim_init(&p, td_clock);
    framer_init(&td_rx);
    const uint8_t *dummy;
    uint8_t n;
    framer_push(&td_rx, 0, &dummy, &n);
    fw_init(&td->fw);
    static const uint8_t sync = 0;
    sim_rx_feed(&sync, 1, td_clock_us);
}

void td_stop(testdev_t *td)
{
    if (td->edges)
        fclose(td->edges);
    td->edges = 0;
}

void td_send_raw(testdev_t *td, const uint8_t *bytes, uint16_t n)
{
    (void)td;
    CHECK_EQ(sim_rx_feed(bytes, n, td_clock_us), n);
}

void td_send(testdev_t *td, uint8_t type, const uint8_t *body, uint8_t n)
{
    uint8_t payload[PROTO_PAYLOAD_MAX], wire[PROTO_WIRE_MAX];
    payload[0] = type;
    payload[1] = td->host_seq++;
    if (n)
        memcpy(payload + 2, body, n);
    uint8_t len = proto_frame(payload, (uint8_t)(n + 2u), wire);
    td_send_raw(td, wire, len);
}

void td_pulse(testdev_t *td, uint32_t frame_id, uint16_t width_us)
{
    uint8_t body[BODY_PULSE];
    le_put_u32(body, frame_id);
    le_put_u16(body + 4, width_us);
    td_send(td, MSG_PULSE, body, BODY_PULSE);
}

void td_pulse_by(testdev_t *td, uint32_t frame_id, uint32_t deadline_us)
{
    uint8_t body[BODY_PULSE_BY];
    le_put_u32(body, frame_id);
    le_put_u32(body + 4, deadline_us);
    td_send(td, MSG_PULSE_BY, body, BODY_PULSE_BY);
}

void td_config(testdev_t *td, uint16_t width_us, uint8_t pol, uint8_t bc_s, uint8_t bc_ms)
{
    uint8_t b[BODY_CONFIG];
    le_put_u16(b, width_us);
    b[2] = pol;
    b[3] = bc_s;
    b[4] = bc_ms;
    le_put_u16(b + 5, 0);
    le_put_u16(b + 7, 0);
    td_send(td, MSG_CONFIG, b, BODY_CONFIG);
}

static void td_collect(testdev_t *td)
{
    uint8_t buf[256];
    uint16_t n;
    while ((n = sim_tx_take(buf, sizeof buf)) > 0) {
        for (uint16_t i = 0; i < n; i++) {
            const uint8_t *p;
            uint8_t len;
            if (framer_push(&td_rx, buf[i], &p, &len) != FRAMER_FRAME)
                continue;
            if (td->nreplies >= TD_MAX_REPLIES)
                memmove(td->replies, td->replies + 1, sizeof(reply_t) * (TD_MAX_REPLIES - 1));
            reply_t *r = &td->replies[td->nreplies < TD_MAX_REPLIES ? td->nreplies++ : TD_MAX_REPLIES - 1];
            r->type = p[0];
            r->seq = p[1];
            r->body_len = (uint8_t)(len - 2u);
            memcpy(r->body, p + 2, r->body_len);
        }
    }
}

void td_run(testdev_t *td, uint32_t dt_us, uint32_t step_us)
{
    uint32_t left = dt_us;
    fw_poll(&td->fw);
    td_collect(td);
    while (left) {
        uint32_t s = left < step_us ? left : step_us;
        td_clock_us += s;
        left -= s;
        fw_poll(&td->fw);
        td_collect(td);
    }
}

const reply_t *td_find(testdev_t *td, uint8_t type, int *from)
{
    for (int i = *from; i < td->nreplies; i++) {
        if (td->replies[i].type == type) {
            *from = i + 1;
            return &td->replies[i];
        }
    }
    return 0;
}

int td_count(testdev_t *td, uint8_t type)
{
    int c = 0;
    for (int i = 0; i < td->nreplies; i++)
        c += td->replies[i].type == type;
    return c;
}

int td_edges(testdev_t *td, uint32_t *t_us, uint8_t *level, int max)
{
    fflush(td->edges);
    rewind(td->edges);
    int n = 0;
    unsigned long t;
    unsigned l;
    while (n < max && fscanf(td->edges, "%lu,%u\n", &t, &l) == 2) {
        t_us[n] = (uint32_t)t;
        level[n] = (uint8_t)l;
        n++;
    }
    fseek(td->edges, 0, SEEK_END);
    return n;
}
