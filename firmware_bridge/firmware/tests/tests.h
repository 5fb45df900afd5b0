/* tests.h - the C unit test groups and the host-side device driver they share. */
#ifndef VPG_TESTS_H
#define VPG_TESTS_H

#include <stdint.h>
#include <stdio.h>

#include "../src/core/fw.h"

int test_vectors(const char *path);
void test_codec(void);
void test_core(void);
void test_output(void);
void test_ack_mask(void);
void test_ack_repeat(void);

/* A device on the simulated board with a hand-set clock. */
typedef struct reply {
    uint8_t type;
    uint8_t seq;
    uint8_t body[64];
    uint8_t body_len;
} reply_t;

#define TD_MAX_REPLIES 128

typedef struct testdev {
    fw_t fw;
    uint8_t host_seq;
    reply_t replies[TD_MAX_REPLIES];
    int nreplies;
    FILE *edges; /* edge log of the simulated pin (tmpfile) */
} testdev_t;

extern uint32_t td_clock_us;

void td_start(testdev_t *td, uint32_t boot_us, int32_t pd_latency_us);
void td_stop(testdev_t *td);
/* Send a host message (type, body) as wire bytes at the current time. */
void td_send(testdev_t *td, uint8_t type, const uint8_t *body, uint8_t n);
void td_send_raw(testdev_t *td, const uint8_t *bytes, uint16_t n);
/* PULSE, PULSE_BY, and CONFIG (heartbeat and host timeout 0 = off). */
void td_pulse(testdev_t *td, uint32_t frame_id, uint16_t width_us);
void td_pulse_by(testdev_t *td, uint32_t frame_id, uint32_t deadline_us);
void td_config(testdev_t *td, uint16_t width_us, uint8_t pol, uint8_t bc_s, uint8_t bc_ms);
/* Advance the clock by dt_us in steps of at most step_us, polling the device
 * and collecting its replies. */
void td_run(testdev_t *td, uint32_t dt_us, uint32_t step_us);
/* First reply of the given type after index *from (updated); NULL if none. */
const reply_t *td_find(testdev_t *td, uint8_t type, int *from);
int td_count(testdev_t *td, uint8_t type);
/* Read the pin edge log: up to max (t_us, level) pairs; returns the count. */
int td_edges(testdev_t *td, uint32_t *t_us, uint8_t *level, int max);

#endif
