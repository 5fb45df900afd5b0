/* fw_output.c - sync output scheduling: frame pulses (queue depth 4 behind
 * the active one, 10 us gap), barcodes between pulses, the safe state, and
 * accounting of the edges the board has produced (PROTOCOL.md sections 1, 4, 5).
 * A frame pulse's ACK_MASK goes out when the board has produced its leading
 * edge; it carries the fired-frame history of the 32 frame ids before it.
 * While pulses arrive, each HEARTBEAT is followed by the latest ACK_MASK again. */
#include "barcode.h"
#include "fw_internal.h"
#include "le.h"

/* Push one edge; returns the time the board scheduled it at. */
static uint32_t fw_out_push(fw_t *fw, uint32_t t_us, uint8_t active, uint8_t kind)
{
    fw->edge_kind[fw->out_pushed % HAL_OUT_DEPTH] = kind;
    fw->out_pushed++;
    t_us = hal_out_push(t_us, active);
    fw->out_tail_us = t_us;
    return t_us;
}

uint32_t fw_fired_mask(uint32_t prev_frame, uint32_t prev_mask, uint8_t prev_valid, uint32_t frame)
{
    uint32_t d = frame - prev_frame;
    if (!prev_valid || d == 0u || d > 32u)
        return 0; /* first edge since boot, a repeat, a jump, or ids went back */
    if (d == 32u)
        return UINT32_C(1) << 31; /* the whole previous mask is shifted out */
    return (prev_mask << d) | (UINT32_C(1) << (d - 1u));
}

/* Send the ACK_MASK of the latest leading edge (the history's). */
static void fw_out_send_ack_mask(fw_t *fw)
{
    uint8_t *b = fw_body(fw);
    le_put_u32(b, fw->hist_frame);
    le_put_u32(b + 4, fw->hist_t_us);
    le_put_u32(b + 8, fw->hist_prev_t_us);
    le_put_u32(b + 12, fw->hist_mask);
    fw_send(fw, MSG_ACK_MASK, BODY_ACK_MASK);
}

/* Frame `frame`'s leading edge happened at t_us: record it in the history
 * (with the fired-frame history before it), then send its ACK_MASK. The
 * history advances even if the reply is dropped (tx full): a later ACK_MASK
 * still reports it. */
static void fw_out_ack_mask(fw_t *fw, uint32_t frame, uint32_t t_us)
{
    uint32_t mask = fw_fired_mask(fw->hist_frame, fw->hist_mask, fw->hist_valid, frame);
    fw->hist_prev_t_us = mask ? fw->hist_t_us : 0u; /* bit d-1 = the previous edge */
    fw->hist_frame = frame;
    fw->hist_mask = mask;
    fw->hist_t_us = t_us;
    fw->hist_valid = 1;
    fw_out_send_ack_mask(fw);
}

void fw_out_ack_mask_again(fw_t *fw)
{
    if (fw->hist_valid)
        fw_out_send_ack_mask(fw); /* the history unchanged */
}

void fw_out_ack_repeat(fw_t *fw)
{
    uint8_t due = fw->hist_valid && fw->hb_pulse_seen;
    fw->hb_pulse_seen = 0;
    if (due)
        fw_out_send_ack_mask(fw); /* the history unchanged */
}

/* The leading edge of the oldest scheduled pulse happened: acknowledge it. */
static void fw_out_ack(fw_t *fw)
{
    if (!fw->ack_count)
        return;
    uint32_t frame = fw->ack_frame[fw->ack_head];
    uint32_t t_us = fw->ack_t_us[fw->ack_head];
    fw->ack_head = (uint8_t)((fw->ack_head + 1u) % FW_ACK_RING);
    fw->ack_count--;
    fw_out_ack_mask(fw, frame, t_us);
}

static void fw_out_count(fw_t *fw, uint32_t done)
{
    while (fw->out_done != done) {
        uint8_t kind = fw->edge_kind[fw->out_done % HAL_OUT_DEPTH];
        if (kind == EDGE_FRAME_LEAD) {
            fw->n.pulses++;
            fw_out_ack(fw);
        }
        else if (kind == EDGE_FRAME_TRAIL && fw->frames_outstanding)
            fw->frames_outstanding--;
        else if (kind == EDGE_BARCODE_LAST)
            fw->barcode_active = 0;
        fw->out_done++;
    }
}

void fw_out_account(fw_t *fw)
{
    fw_out_count(fw, hal_out_done());
}

void fw_out_safe(fw_t *fw)
{
    uint32_t done = hal_out_safe(fw->cfg.polarity);
    fw_out_count(fw, done);
    fw->ack_count = 0; /* pulses whose leading edge did not happen: no edge, no ACK_MASK, no history */
    fw->out_pushed = done;
    fw->frames_outstanding = 0;
    fw->barcode_active = 0;
}

/* Earliest start of a new train: now + lead, or 10 us after the last edge
 * still to come. */
static uint32_t fw_out_earliest(fw_t *fw)
{
    uint32_t start = hal_now_us() + hal_out_lead_us();
    if (fw->out_pushed != fw->out_done) {
        uint32_t after_tail = fw->out_tail_us + FW_PULSE_GAP_US;
        if (fw_tdiff(after_tail, start) > 0)
            start = after_tail;
    }
    return start;
}

uint8_t fw_out_pulse(fw_t *fw, uint32_t frame_id, uint32_t width_us, const uint32_t *deadline_us)
{
    if (width_us < FW_PULSE_MIN_US || width_us > FW_PULSE_MAX_US)
        return ERR_BAD_ARG;
    fw_out_account(fw);
    uint8_t outstanding = (uint8_t)(fw->frames_outstanding + fw->barcode_active);
    if (outstanding > FW_PULSE_QUEUE || fw->ack_count >= FW_ACK_RING || hal_out_free() < 2)
        return ERR_BUSY;
    uint32_t earliest = fw_out_earliest(fw);
    if (deadline_us && fw_tdiff(earliest, *deadline_us) > 0)
        return ERR_LATE;
    uint32_t start = fw_out_push(fw, earliest, 1, EDGE_FRAME_LEAD);
    fw_out_push(fw, start + width_us, 0, EDGE_FRAME_TRAIL);
    fw->frames_outstanding++;
    uint8_t i = (uint8_t)((fw->ack_head + fw->ack_count) % FW_ACK_RING);
    fw->ack_frame[i] = frame_id;
    fw->ack_t_us[i] = start;
    fw->ack_count++;
    return 0;
}

static uint8_t fw_barcode_due(fw_t *fw, uint32_t now)
{
    if (!fw->cfg.barcode_interval_s || (fw->flags & STATUS_STOPPED))
        return 0;
    if (fw->barcode_active || fw->frames_outstanding || fw->out_pushed != fw->out_done)
        return 0;
    if (hal_out_free() < 2u * BARCODE_MAX_RUNS + 1u)
        return 0;
    return fw_tdiff(now, fw->next_barcode_us) >= 0;
}

void fw_out_barcode_poll(fw_t *fw)
{
    uint32_t now = hal_now_us();
    if (!fw_barcode_due(fw, now))
        return;
    uint8_t start[BARCODE_MAX_RUNS];
    uint8_t len[BARCODE_MAX_RUNS];
    uint8_t runs = barcode_runs(fw->n.pulses, start, len);
    uint32_t bit_us = (uint32_t)fw->cfg.barcode_bit_ms * 1000u;
    uint32_t t0 = fw_out_push(fw, now + hal_out_lead_us(), 1, EDGE_BARCODE);
    for (uint8_t k = 0; k < runs; k++) {
        uint32_t lead = t0 + start[k] * bit_us;
        if (k)
            fw_out_push(fw, lead, 1, EDGE_BARCODE);
        fw_out_push(fw, lead + len[k] * bit_us, 0, EDGE_BARCODE);
    }
    /* End marker: an inactive-to-inactive edge just after the last bit time
     * (10 us later, so it never coincides with a trailing edge), so pulses
     * queued behind the barcode cannot overlap its 0 bits. */
    fw_out_push(fw, t0 + BARCODE_TOTAL_BITS * bit_us + FW_PULSE_GAP_US, 0, EDGE_BARCODE_LAST);
    fw->barcode_active = 1;
    fw->next_barcode_us = now + (uint32_t)fw->cfg.barcode_interval_s * 1000000u;
}
