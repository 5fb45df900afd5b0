/* fw.c - the device core: receive path, message handlers, periodic work
 * (PROTOCOL.md sections 1, 3, 4). Output scheduling is in fw_output.c. */
#include "fw.h"

#include "fw_internal.h"
#include "le.h"

static const fw_config_t FW_DEFAULTS = {1000u, 0u, 0u, 10u, 1000u, 2000u};

void fw_init(fw_t *fw)
{
    uint8_t *p = (uint8_t *)fw;
    for (uint16_t i = 0; i < sizeof *fw; i++)
        p[i] = 0; /* also the ACK_MASK history: hist_valid 0, nothing fired since boot */
    fw->cfg = FW_DEFAULTS;
    framer_init(&fw->rx);
    uint32_t now = hal_now_us();
    fw->last_rx_us = now;
    fw->next_heartbeat_us = now; /* one HEARTBEAT at boot: its status 0 tells a host that the device rebooted */
    fw->last_error_us = now - FW_ERROR_SPACING_US;
    fw->out_done = hal_out_done();
    fw->out_pushed = fw->out_done;
    fw_out_safe(fw);
}

void fw_send(fw_t *fw, uint8_t type, uint8_t body_len)
{
    fw->payload[0] = type;
    fw->payload[1] = fw->tx_seq++;
    uint8_t n = proto_frame(fw->payload, (uint8_t)(body_len + 2u), fw->wire);
    if (!hal_tx_write(fw->wire, n))
        fw->n.tx_dropped++;
}

void fw_send_error(fw_t *fw, uint8_t code, uint8_t ref_type, uint8_t ref_seq)
{
    uint32_t now = hal_now_us();
    if (fw_tdiff(now, fw->last_error_us) < (int32_t)FW_ERROR_SPACING_US) {
        fw->n.errors_suppressed++;
        return;
    }
    fw->last_error_us = now;
    uint8_t *b = fw_body(fw);
    b[0] = code;
    b[1] = ref_type;
    b[2] = ref_seq;
    fw_send(fw, MSG_ERROR, BODY_ERROR);
}

void fw_send_refusal(fw_t *fw, uint8_t code, uint8_t ref_type, uint8_t ref_seq)
{
    uint8_t *b = fw_body(fw);
    b[0] = code;
    b[1] = ref_type;
    b[2] = ref_seq;
    fw_send(fw, MSG_ERROR, BODY_ERROR);
}

uint8_t fw_status(const fw_t *fw)
{
    uint8_t s = fw->flags;
    if (fw->frames_outstanding)
        s |= STATUS_PULSE_ACTIVE;
    if (fw->barcode_active)
        s |= STATUS_BARCODE_ACTIVE;
    return s;
}

static void fw_on_hello(fw_t *fw)
{
    /* A lone delimiter first (PROTOCOL.md section 3 allows it): a host that
     * just opened the port, with its receiver not yet in sync, then gets this
     * INFO instead of discarding it as a partial frame. */
    static const uint8_t delimiter = 0;
    hal_tx_write(&delimiter, 1);
    uint8_t *b = fw_body(fw);
    b[0] = PROTO_VERSION;
    b[1] = FW_VERSION_MAJOR;
    b[2] = FW_VERSION_MINOR;
    b[3] = FW_VERSION_PATCH;
    le_put_u32(b + 4, hal_device_id());
    le_put_u32(b + 8, hal_cpu_hz());
    le_put_u32(b + 12, 1000000u);
    fw_send(fw, MSG_INFO, BODY_INFO);
}

/* PULSE and PULSE_BY: schedule the frame pulse (its ACK_MASK follows its
 * leading edge, fw_output.c), or refuse it (ERROR, one per pulse, then the
 * latest ACK_MASK again: 0.3.1); either way the next HEARTBEAT repeats the
 * latest ACK_MASK. PULSE_BY
 * carries a deadline in this device's clock, which the host knows only after
 * a CONFIG since boot. */
static void fw_pulse(fw_t *fw, uint8_t type, uint8_t seq, uint32_t frame_id, uint32_t width,
                     const uint32_t *deadline_us)
{
    uint8_t err = ERR_NOT_CONFIGURED;
    fw->hb_pulse_seen = 1; /* any outcome: the next HEARTBEAT repeats the latest ACK_MASK */
    if (!deadline_us || (fw->flags & STATUS_CONFIGURED))
        err = fw_out_pulse(fw, frame_id, width ? width : fw->cfg.pulse_width_us, deadline_us);
    if (err) {
        if (err == ERR_LATE)
            fw->n.pulses_late++;
        fw_send_refusal(fw, err, type, seq);
        fw_out_ack_mask_again(fw); /* a run of refusals still reports the latest edges */
        return;
    }
    fw->flags &= (uint8_t)~STATUS_STOPPED;
}

static void fw_on_pulse(fw_t *fw, const uint8_t *body, uint8_t seq)
{
    fw_pulse(fw, MSG_PULSE, seq, le_get_u32(body), le_get_u16(body + 4), 0);
}

static void fw_on_pulse_by(fw_t *fw, const uint8_t *body, uint8_t seq)
{
    uint32_t deadline = le_get_u32(body + 4);
    fw_pulse(fw, MSG_PULSE_BY, seq, le_get_u32(body), 0u, &deadline);
}

static void fw_on_ping(fw_t *fw, const uint8_t *body, uint32_t t_rx_us)
{
    uint8_t *b = fw_body(fw);
    for (uint8_t i = 0; i < 4; i++)
        b[i] = body[i];
    le_put_u32(b + 4, t_rx_us);
    le_put_u32(b + 8, hal_now_us());
    fw_send(fw, MSG_PONG, BODY_PONG);
}

static uint8_t fw_config_valid(const fw_config_t *c)
{
    if (c->pulse_width_us < FW_PULSE_MIN_US || c->pulse_width_us > FW_PULSE_MAX_US)
        return 0;
    if (c->polarity > 1u)
        return 0;
    return !(c->barcode_interval_s && c->barcode_bit_ms == 0u);
}

static void fw_on_config(fw_t *fw, const uint8_t *body, uint8_t seq)
{
    fw_config_t c;
    c.pulse_width_us = le_get_u16(body);
    c.polarity = body[2];
    c.barcode_interval_s = body[3];
    c.barcode_bit_ms = body[4];
    c.heartbeat_ms = le_get_u16(body + 5);
    c.host_timeout_ms = le_get_u16(body + 7);
    if (!fw_config_valid(&c)) {
        fw_send_error(fw, ERR_BAD_ARG, MSG_CONFIG, seq);
        return;
    }
    uint8_t polarity_changed = c.polarity != fw->cfg.polarity;
    fw->cfg = c;
    if (polarity_changed)
        fw_out_safe(fw);
    uint32_t now = hal_now_us();
    fw->flags = (uint8_t)((fw->flags | STATUS_CONFIGURED) & ~STATUS_STOPPED);
    fw->next_heartbeat_us = now + (uint32_t)c.heartbeat_ms * 1000u;
    fw->next_barcode_us = now + (uint32_t)c.barcode_interval_s * 1000000u;
    uint8_t *b = fw_body(fw);
    for (uint8_t i = 0; i < BODY_CONFIG; i++)
        b[i] = body[i];
    fw_send(fw, MSG_CONFIG_ACK, BODY_CONFIG);
}

static void fw_on_stop(fw_t *fw)
{
    fw_out_safe(fw);
    fw->flags |= STATUS_STOPPED;
    le_put_u32(fw_body(fw), hal_now_us());
    fw_send(fw, MSG_STOPPED, BODY_STOPPED);
}

/* Sequence check (section 3): returns 1 if the message is a duplicate. */
static uint8_t fw_seq_duplicate(fw_t *fw, uint8_t type, uint8_t seq)
{
    if (fw->rx_seq_valid && type != MSG_HELLO) {
        if (seq == fw->rx_last_seq) {
            fw->n.rx_duplicates++;
            return 1;
        }
        fw->n.rx_lost += (uint8_t)(seq - (uint8_t)(fw->rx_last_seq + 1u));
    }
    fw->rx_last_seq = seq;
    fw->rx_seq_valid = 1;
    return 0;
}

static void fw_dispatch(fw_t *fw, uint8_t type, uint8_t seq, const uint8_t *body,
                        uint32_t t_rx_us)
{
    switch (type) {
    case MSG_HELLO: fw_on_hello(fw); break;
    case MSG_PULSE: fw_on_pulse(fw, body, seq); break;
    case MSG_PULSE_BY: fw_on_pulse_by(fw, body, seq); break;
    case MSG_PING: fw_on_ping(fw, body, t_rx_us); break;
    case MSG_CONFIG: fw_on_config(fw, body, seq); break;
    case MSG_STOP: fw_on_stop(fw); break;
    default: break;
    }
}

static void fw_on_payload(fw_t *fw, const uint8_t *p, uint8_t n, uint32_t t_rx_us)
{
    uint8_t type = p[0];
    uint8_t seq = p[1];
    int8_t body_len = proto_body_len(type);
    if (body_len < 0 || type >= 0x80u) {
        fw->n.rx_errors++;
        fw_send_error(fw, ERR_UNKNOWN_TYPE, type, seq);
        return;
    }
    if ((uint8_t)(n - 2u) != (uint8_t)body_len) {
        fw->n.rx_errors++;
        fw_send_error(fw, ERR_BAD_LENGTH, type, seq);
        return;
    }
    fw->n.rx_frames++;
    fw->last_rx_us = hal_now_us();
    if (fw_seq_duplicate(fw, type, seq))
        return;
    fw_dispatch(fw, type, seq, p + 2, t_rx_us);
}

static void fw_on_frame(fw_t *fw, enum framer_result r, const uint8_t *p, uint8_t n,
                        uint32_t t_rx_us)
{
    switch (r) {
    case FRAMER_FRAME: fw_on_payload(fw, p, n, t_rx_us); return;
    case FRAMER_MORE:
    case FRAMER_EMPTY: return;
    case FRAMER_PARTIAL: fw->n.rx_errors++; return;
    case FRAMER_OVERRUN:
        fw->n.rx_errors++;
        fw->flags |= STATUS_RX_OVERRUN;
        fw_send_error(fw, ERR_OVERRUN, 0, 0);
        return;
    case FRAMER_BAD_COBS:
    case FRAMER_SHORT:
        fw->n.rx_errors++;
        fw_send_error(fw, ERR_BAD_LENGTH, 0, 0);
        return;
    case FRAMER_BAD_CRC:
        fw->n.rx_errors++;
        fw_send_error(fw, ERR_BAD_CRC, 0, 0);
        return;
    }
}

static void fw_poll_rx(fw_t *fw)
{
    uint8_t byte;
    uint32_t t_us;
    for (uint8_t i = 0; i < FW_RX_BYTES_PER_POLL && hal_rx_pop(&byte, &t_us); i++) {
        const uint8_t *p = 0;
        uint8_t n = 0;
        enum framer_result r = framer_push(&fw->rx, byte, &p, &n);
        if (r != FRAMER_MORE)
            fw_on_frame(fw, r, p, n, t_us);
    }
    if (hal_rx_overrun())
        fw->flags |= STATUS_RX_OVERRUN;
}

static void fw_poll_photodiode(fw_t *fw)
{
    uint8_t rising;
    uint32_t t_us, count;
    for (uint8_t i = 0; i < 4 && hal_pd_pop(&rising, &t_us, &count); i++) {
        uint8_t *b = fw_body(fw);
        b[0] = rising;
        le_put_u32(b + 1, t_us);
        le_put_u32(b + 5, count);
        fw_send(fw, MSG_PHOTODIODE, BODY_PHOTODIODE);
    }
}

static void fw_poll_heartbeat(fw_t *fw, uint32_t now)
{
    if (!fw->cfg.heartbeat_ms || fw_tdiff(now, fw->next_heartbeat_us) < 0)
        return;
    uint32_t period = (uint32_t)fw->cfg.heartbeat_ms * 1000u;
    fw->next_heartbeat_us += period;
    if (fw_tdiff(now, fw->next_heartbeat_us) >= 0)
        fw->next_heartbeat_us = now + period; /* fell behind: no burst */
    uint8_t *b = fw_body(fw);
    le_put_u32(b, now);
    b[4] = fw_status(fw);
    le_put_u32(b + 5, fw->n.pulses);
    le_put_u32(b + 9, fw->n.rx_frames);
    le_put_u16(b + 13, fw->n.rx_errors);
    le_put_u16(b + 15, fw->n.tx_dropped);
    fw_send(fw, MSG_HEARTBEAT, BODY_HEARTBEAT);
    fw_out_ack_repeat(fw);
}

static void fw_poll_host_timeout(fw_t *fw, uint32_t now)
{
    if (!fw->cfg.host_timeout_ms || (fw->flags & STATUS_STOPPED))
        return;
    if (fw_tdiff(now, fw->last_rx_us) <= (int32_t)((uint32_t)fw->cfg.host_timeout_ms * 1000u))
        return;
    fw_out_safe(fw);
    fw->flags |= STATUS_STOPPED | STATUS_HOST_TIMEOUT;
    fw->n.host_timeouts++;
}

void fw_poll(fw_t *fw)
{
    fw_poll_rx(fw);
    fw_out_account(fw);
    fw_poll_photodiode(fw);
    fw_out_barcode_poll(fw);
    uint32_t now = hal_now_us();
    fw_poll_heartbeat(fw, now);
    fw_poll_host_timeout(fw, now);
}
