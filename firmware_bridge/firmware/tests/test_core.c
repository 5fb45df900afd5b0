/* test_core.c - message handling of the core on the simulated board:
 * HELLO/INFO, PING/PONG timestamps, CONFIG validation and echo, STOP,
 * heartbeat counters, host timeout, sequence numbers, corrupt input, ERROR
 * rate limiting and transmit overflow. */
#include <string.h>

#include "../src/core/le.h"
#include "../src/core/proto.h"
#include "../src/sim/hal_sim.h"
#include "check.h"
#include "tests.h"

static void config_body(uint8_t *b, uint16_t width, uint8_t pol, uint8_t bc_s, uint8_t bc_ms,
                        uint16_t hb_ms, uint16_t timeout_ms)
{
    le_put_u16(b, width);
    b[2] = pol;
    b[3] = bc_s;
    b[4] = bc_ms;
    le_put_u16(b + 5, hb_ms);
    le_put_u16(b + 7, timeout_ms);
}

static void test_hello_info(void)
{
    testdev_t td;
    td_start(&td, 1000u, -1);
    td_send(&td, MSG_HELLO, 0, 0);
    td_run(&td, 100, 10);
    int at = 0;
    const reply_t *r = td_find(&td, MSG_INFO, &at);
    CHECK(r != 0);
    if (r) {
        CHECK_EQ(r->body_len, BODY_INFO);
        CHECK_EQ(r->body[0], PROTO_VERSION);
        CHECK_EQ(le_get_u32(r->body + 4), 0x12345678u);
        CHECK_EQ(le_get_u32(r->body + 12), 1000000u);
        CHECK_EQ(r->seq, 0u);
    }
    CHECK_EQ(td.fw.n.rx_frames, 1u);
    td_stop(&td);
}

static void test_ping_pong(void)
{
    testdev_t td;
    td_start(&td, 5000000u, -1);
    uint8_t token[4];
    le_put_u32(token, 0xDEADBEEFu);
    td_send(&td, MSG_PING, token, 4);
    uint32_t t_sent = td_clock_us;
    td_clock_us += 37; /* the device gets to it 37 us later */
    td_run(&td, 0, 1);
    int at = 0;
    const reply_t *r = td_find(&td, MSG_PONG, &at);
    CHECK(r != 0);
    if (r) {
        CHECK_EQ(le_get_u32(r->body), 0xDEADBEEFu);
        CHECK_EQ(le_get_u32(r->body + 4), t_sent);      /* delimiter receive time */
        CHECK_EQ(le_get_u32(r->body + 8), t_sent + 37u); /* queued for sending */
    }
    td_stop(&td);
}

static void test_config(void)
{
    testdev_t td;
    td_start(&td, 0u, -1);
    uint8_t b[BODY_CONFIG];
    config_body(b, 500, 0, 0, 10, 250, 0);
    td_send(&td, MSG_CONFIG, b, BODY_CONFIG);
    td_run(&td, 10, 10);
    int at = 0;
    const reply_t *r = td_find(&td, MSG_CONFIG_ACK, &at);
    CHECK(r != 0 && r->body_len == BODY_CONFIG && memcmp(r->body, b, BODY_CONFIG) == 0);
    CHECK_EQ(td.fw.cfg.pulse_width_us, 500u);
    CHECK(fw_status(&td.fw) & STATUS_CONFIGURED);
    /* invalid: width 5 us, polarity 2, barcode with 0 ms bits */
    uint8_t bad[3][BODY_CONFIG];
    config_body(bad[0], 5, 0, 0, 10, 250, 0);
    config_body(bad[1], 500, 2, 0, 10, 250, 0);
    config_body(bad[2], 500, 0, 3, 0, 250, 0);
    for (int i = 0; i < 3; i++) {
        td_send(&td, MSG_CONFIG, bad[i], BODY_CONFIG);
        td_run(&td, 200000, 10000); /* past the ERROR rate limit */
        const reply_t *e = td_find(&td, MSG_ERROR, &at);
        CHECK(e != 0 && e->body[0] == ERR_BAD_ARG && e->body[1] == MSG_CONFIG);
    }
    CHECK_EQ(td.fw.cfg.pulse_width_us, 500u);
    /* heartbeats now every 250 ms */
    int before = td_count(&td, MSG_HEARTBEAT);
    td_run(&td, 1000000, 1000);
    CHECK(td_count(&td, MSG_HEARTBEAT) - before >= 4 && td_count(&td, MSG_HEARTBEAT) - before <= 5);
    td_stop(&td);
}

static void test_heartbeat_counters(void)
{
    testdev_t td;
    td_start(&td, 0u, -1);
    uint8_t body[BODY_PULSE];
    le_put_u32(body, 1);
    le_put_u16(body + 4, 100);
    td_send(&td, MSG_PULSE, body, BODY_PULSE);
    const uint8_t junk[] = {0x07, 0x33, 0x44, 0x00}; /* COBS ok, CRC bad */
    td_send_raw(&td, junk, sizeof junk);
    td_run(&td, 1000500, 500);
    int at = 0;
    const reply_t *hb = td_find(&td, MSG_HEARTBEAT, &at);
    CHECK(hb != 0 && le_get_u32(hb->body) == 0u && !(hb->body[4] & STATUS_CONFIGURED)); /* at boot */
    hb = td_find(&td, MSG_HEARTBEAT, &at);
    CHECK(hb != 0);
    if (hb) {
        CHECK_EQ(hb->body_len, BODY_HEARTBEAT);
        CHECK_EQ(le_get_u32(hb->body + 5), 1u);  /* pulses */
        CHECK_EQ(le_get_u32(hb->body + 9), 1u);  /* rx_frames */
        CHECK_EQ(le_get_u16(hb->body + 13), 1u); /* rx_errors */
        CHECK_EQ(le_get_u16(hb->body + 15), 0u);
        uint32_t t = le_get_u32(hb->body);
        CHECK(t >= 1000000u && t <= 1000500u);
    }
    td_stop(&td);
}

static void test_host_timeout(void)
{
    testdev_t td;
    td_start(&td, 0u, -1);
    uint8_t b[BODY_CONFIG];
    config_body(b, 1000, 0, 0, 10, 0, 100);
    td_send(&td, MSG_CONFIG, b, BODY_CONFIG);
    td_run(&td, 50000, 1000);
    uint8_t body[BODY_PULSE];
    le_put_u32(body, 9);
    le_put_u16(body + 4, 60000);
    td_send(&td, MSG_PULSE, body, BODY_PULSE);
    td_run(&td, 10000, 1000);
    CHECK_EQ(sim_pin_level(), 1u);
    CHECK(!(fw_status(&td.fw) & STATUS_HOST_TIMEOUT));
    td_run(&td, 100000, 1000); /* 100 ms of silence */
    CHECK(fw_status(&td.fw) & STATUS_HOST_TIMEOUT);
    CHECK(fw_status(&td.fw) & STATUS_STOPPED);
    CHECK_EQ(sim_pin_level(), 0u); /* safe state cut the 60 ms pulse short */
    CHECK_EQ(td.fw.n.host_timeouts, 1u);
    td_stop(&td);
}

static void test_stop(void)
{
    testdev_t td;
    td_start(&td, 0u, -1);
    uint8_t body[BODY_PULSE];
    for (uint32_t i = 0; i < 3; i++) {
        le_put_u32(body, i);
        le_put_u16(body + 4, 20000);
        td_send(&td, MSG_PULSE, body, BODY_PULSE);
    }
    td_run(&td, 1000, 100);
    CHECK_EQ(sim_pin_level(), 1u);
    td_send(&td, MSG_STOP, 0, 0);
    td_run(&td, 100, 10);
    int at = 0;
    const reply_t *r = td_find(&td, MSG_STOPPED, &at);
    CHECK(r != 0 && r->body_len == BODY_STOPPED);
    CHECK_EQ(sim_pin_level(), 0u);
    td_run(&td, 100000, 1000);
    uint32_t t[16];
    uint8_t l[16];
    CHECK_EQ(td_edges(&td, t, l, 16), 2); /* one rise, one forced fall; queued pulses dropped */
    CHECK_EQ(td.fw.n.pulses, 1u);
    CHECK(fw_status(&td.fw) & STATUS_STOPPED);
    td_stop(&td);
}

static void test_sequence_numbers(void)
{
    testdev_t td;
    td_start(&td, 0u, -1);
    uint8_t token[4] = {1, 2, 3, 4};
    td_send(&td, MSG_PING, token, 4);
    td.host_seq--; /* resend with the same seq: a duplicate */
    td_send(&td, MSG_PING, token, 4);
    td.host_seq += 3; /* three messages lost */
    td_send(&td, MSG_PING, token, 4);
    td_run(&td, 100, 10);
    CHECK_EQ(td_count(&td, MSG_PONG), 2);
    CHECK_EQ(td.fw.n.rx_duplicates, 1u);
    CHECK_EQ(td.fw.n.rx_lost, 3u);
    /* device replies are numbered 0, 1, ... */
    CHECK_EQ(td.replies[0].seq, 0u);
    CHECK_EQ(td.replies[1].seq, 1u);
    td_stop(&td);
}

static void test_corrupt_input(void)
{
    testdev_t td;
    td_start(&td, 0u, -1);
    const uint8_t unknown[] = {MSG_INFO, 0}; /* device->host type sent to the device */
    td_send(&td, unknown[0], 0, 0);
    td_run(&td, 200000, 10000);
    int at = 0;
    const reply_t *e = td_find(&td, MSG_ERROR, &at);
    CHECK(e != 0 && e->body[0] == ERR_UNKNOWN_TYPE && e->body[1] == MSG_INFO);
    uint8_t short_body[2] = {0, 0};
    td_send(&td, MSG_PING, short_body, 2);
    td_run(&td, 200000, 10000);
    e = td_find(&td, MSG_ERROR, &at);
    CHECK(e != 0 && e->body[0] == ERR_BAD_LENGTH && e->body[1] == MSG_PING);
    uint8_t noise[300];
    for (int i = 0; i < 300; i++)
        noise[i] = (uint8_t)(i * 7 + 3) | 1u;
    td_send_raw(&td, noise, sizeof noise); /* overrun */
    td_send(&td, MSG_HELLO, 0, 0);         /* its delimiter ends the overrun */
    td_send(&td, MSG_HELLO, 0, 0);         /* resynced: answered */
    td_run(&td, 200000, 10000);
    e = td_find(&td, MSG_ERROR, &at);
    CHECK(e != 0 && e->body[0] == ERR_OVERRUN);
    CHECK_EQ(td_count(&td, MSG_INFO), 1);
    CHECK(fw_status(&td.fw) & STATUS_RX_OVERRUN);
    CHECK_EQ(td.fw.n.rx_errors, 3u);
    (void)unknown;
    td_stop(&td);
}

static void test_error_rate_limit(void)
{
    testdev_t td;
    td_start(&td, 0u, -1);
    const uint8_t bad[] = {0x03, 0x11, 0x22, 0x00}; /* short */
    for (int i = 0; i < 50; i++)
        td_send_raw(&td, bad, sizeof bad);
    td_run(&td, 100, 10);
    CHECK_EQ(td.fw.n.rx_errors, 50u);
    CHECK_EQ(td_count(&td, MSG_ERROR), 1);
    CHECK_EQ(td.fw.n.errors_suppressed, 49u);
    td_stop(&td);
}

static void test_tx_overflow(void)
{
    testdev_t td;
    td_start(&td, 0u, -1);
    uint8_t token[4] = {9, 9, 9, 9};
    for (int batch = 0; batch < 2; batch++) { /* 200 PONGs of 18 bytes > 2048-byte tx ring */
        for (int i = 0; i < 100; i++)
            td_send(&td, MSG_PING, token, 4);
        for (int i = 0; i < 20; i++)
            fw_poll(&td.fw);
    }
    CHECK(td.fw.n.tx_dropped > 0u);
    CHECK_EQ(td.fw.n.rx_frames, 200u);
    CHECK_EQ(td.fw.tx_seq, 201u); /* the boot HEARTBEAT, then 200 PONGs: dropped replies still use a seq */
    td_stop(&td);
}

void test_core(void)
{
    test_hello_info();
    test_ping_pong();
    test_config();
    test_heartbeat_counters();
    test_host_timeout();
    test_stop();
    test_sequence_numbers();
    test_corrupt_input();
    test_error_rate_limit();
    test_tx_overflow();
}
