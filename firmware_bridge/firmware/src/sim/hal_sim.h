/* hal_sim.h - a simulated board behind hal.h: the sync output is a virtual
 * pin whose edges happen exactly at their scheduled device times, a
 * simulated display turns each active edge into a photodiode edge after a
 * configurable latency, and the UART is a pair of byte rings.
 *
 * Time comes from a clock function given at init: CLOCK_MONOTONIC in the
 * POSIX host build (src/posix/main_host.c), a hand-set clock in the unit
 * tests. Events due by "now" are processed whenever the core asks the board
 * for something, like hardware that runs on its own. */
#ifndef VPG_HAL_SIM_H
#define VPG_HAL_SIM_H

#include <stdint.h>
#include <stdio.h>

typedef uint32_t (*sim_clock_fn)(void);

typedef struct sim_params {
    uint32_t device_id;
    int32_t pd_latency_us;   /* < 0: no simulated display */
    uint32_t pd_jitter_us;   /* uniform jitter 0..pd_jitter_us added to the latency */
    uint32_t seed;           /* jitter random numbers */
    FILE *edge_log;          /* if set: "t_us,level" per pin edge (physical level) */
} sim_params_t;

#define SIM_RX_RING 1024u
#define SIM_TX_RING 2048u
#define SIM_PD_RING 16u

void sim_init(const sim_params_t *params, sim_clock_fn clock);

/* Process every edge and photodiode event due by now. */
void sim_service(void);

/* Device time of the next scheduled pin or photodiode event; 0 if none. */
uint8_t sim_next_event_us(uint32_t *t_us);

/* UART: bytes from the host arrive at t_us. Returns bytes accepted (the
 * rest is an overrun). */
uint16_t sim_rx_feed(const uint8_t *bytes, uint16_t n, uint32_t t_us);

/* UART: take up to max bytes the device has sent. */
uint16_t sim_tx_take(uint8_t *out, uint16_t max);

/* Put bytes the host could not take back at the front of the tx ring. */
void sim_tx_unget(uint16_t n);

/* An external photodiode edge at device time t_us (must not be in the past). */
void sim_pd_inject(uint8_t rising, uint32_t t_us);

/* Physical level of the sync output now; edges produced since boot. */
uint8_t sim_pin_level(void);

#endif
