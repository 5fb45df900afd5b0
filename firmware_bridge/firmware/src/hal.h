/* hal.h - what the portable core (src/core/fw.c) needs from a board.
 *
 * Each board provides these functions: src/avr/hal_avr.c (ATmega328P),
 * src/sim/hal_sim.c (a simulated board in simulated or host time, used by the
 * POSIX host build and by the unit tests). Times are device microseconds on a
 * free-running 32-bit clock that wraps every 2^32 us.
 *
 * Sync output model: a FIFO of timed edges that the board produces in
 * hardware (output compare), so the time of an edge never depends on when
 * the main loop runs. The core pushes each edge with an absolute time; the
 * board counts edges as they happen.
 */
#ifndef VPG_HAL_H
#define VPG_HAL_H

#include <stdint.h>

/* Edge FIFO depth of every board (a full barcode, 34 edges, plus queued pulses). */
#define HAL_OUT_DEPTH 64u

/* Current device time, us. */
uint32_t hal_now_us(void);

/* Earliest lead, us, between "now" and an edge the core may push first. */
uint32_t hal_out_lead_us(void);

/* Free edge slots in the output FIFO. */
uint8_t hal_out_free(void);

/* Queue an edge: at t_us the sync output becomes active (1) or inactive (0).
 * t_us should be >= hal_now_us() + hal_out_lead_us() and at least 10 us
 * after the previously pushed edge, if that one has not happened yet. Returns
 * the time the edge is scheduled at: t_us, or, if the output was idle and
 * t_us was already too close to pass to the timer, the earliest time the
 * board could still make (so ACK_MASK times always name real edges). */
uint32_t hal_out_push(uint32_t t_us, uint8_t active);

/* Edges produced since boot (wraps at 2^32). */
uint32_t hal_out_done(void);

/* Safe state: drop every queued edge, drive the output inactive now, with
 * the given polarity (0 active high, 1 active low) from now on. Returns
 * hal_out_done() at the moment the queue was dropped. */
uint32_t hal_out_safe(uint8_t active_low);

/* Photodiode input capture: pop one captured edge. Returns 1 and fills
 * rising (1 rising, 0 falling), t_us and count (edges since boot, this one
 * included) if there was one, else 0. */
uint8_t hal_pd_pop(uint8_t *rising, uint32_t *t_us, uint32_t *count);

/* UART receive: pop one byte. Returns 1 and fills byte if there was one;
 * for a 0x00 delimiter t_us is the time it was received (PONG.t_rx_us), for
 * other bytes the board may leave t_us 0. */
uint8_t hal_rx_pop(uint8_t *byte, uint32_t *t_us);

/* UART receive overrun (bytes lost in the board's buffer) since the last call. */
uint8_t hal_rx_overrun(void);

/* UART transmit: queue n bytes, all or nothing. Returns 1 if queued, 0 if
 * the transmit buffer had no room (the caller counts a dropped reply). */
uint8_t hal_tx_write(const uint8_t *bytes, uint8_t n);

/* Identity for INFO. */
uint32_t hal_device_id(void);
uint32_t hal_cpu_hz(void);

#endif
