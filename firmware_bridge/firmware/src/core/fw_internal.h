/* fw_internal.h - helpers shared by fw.c (messages) and fw_output.c (sync
 * output scheduling). Not part of the core's public interface. */
#ifndef VPG_FW_INTERNAL_H
#define VPG_FW_INTERNAL_H

#include <stdint.h>

#include "fw.h"

enum fw_edge_kind {
    EDGE_FRAME_LEAD = 1,
    EDGE_FRAME_TRAIL,
    EDGE_BARCODE,
    EDGE_BARCODE_LAST
};

/* Signed difference a - b of two wrapping 32-bit times, us. */
static inline int32_t fw_tdiff(uint32_t a, uint32_t b)
{
    return (int32_t)(a - b);
}

/* Body buffer of the next message to send (after type and seq). */
static inline uint8_t *fw_body(fw_t *fw)
{
    return fw->payload + 2;
}

/* Frame and queue the message whose body (body_len bytes) is in fw_body(). */
void fw_send(fw_t *fw, uint8_t type, uint8_t body_len);

/* ERROR reply (rate limited, see FW_ERROR_SPACING_US). */
void fw_send_error(fw_t *fw, uint8_t code, uint8_t ref_type, uint8_t ref_seq);

/* ERROR reply refusing one PULSE / PULSE_BY: never rate limited (at most one
 * per pulse the host sent), so the host learns every frame's reason. */
void fw_send_refusal(fw_t *fw, uint8_t code, uint8_t ref_type, uint8_t ref_seq);

/* fw_output.c */
void fw_out_account(fw_t *fw);
void fw_out_safe(fw_t *fw);
/* ACK_MASK.fired_before of a leading edge of frame, given the history of the
 * previous one (prev_valid 0: none since boot): bit i set iff frame
 * (frame - 1 - i) mod 2^32 produced an edge. The history restarts (0) when
 * frame ids repeat (d = 0), jump more than 32 ahead, or go back. */
uint32_t fw_fired_mask(uint32_t prev_frame, uint32_t prev_mask, uint8_t prev_valid, uint32_t frame);
/* Schedule the pulse of frame_id; returns 0, or an ERR_ code (nothing scheduled).
 * With deadline_us non-null the leading edge must start by *deadline_us
 * (device time), else ERR_LATE. Its ACK_MASK is sent when the leading edge
 * has happened (fw_out_account), so a reset, STOP or host timeout in between
 * cancels the pulse and its ACK_MASK together (and it never enters the
 * fired-frame history). */
uint8_t fw_out_pulse(fw_t *fw, uint32_t frame_id, uint32_t width_us, const uint32_t *deadline_us);
void fw_out_barcode_poll(fw_t *fw);
/* Right after a HEARTBEAT: the latest ACK_MASK sent again (same body, next
 * seq) if the history is valid and a PULSE / PULSE_BY arrived (any outcome)
 * since the previous HEARTBEAT, so an ACK_MASK lost before a pause in the
 * pulses is still settled. Never changes the history. */
void fw_out_ack_repeat(fw_t *fw);
/* Send the latest ACK_MASK again now (after a refusal), if any edge since boot. */
void fw_out_ack_mask_again(fw_t *fw);

#endif
