/* msgdesc.c - the section 4 table as data, for the vector tests. */
#include "msgdesc.h"

#include <string.h>

#include "../src/core/proto.h"

static const msg_desc_t DESCS[] = {
    {"HELLO", MSG_HELLO, 0, {{0, 0}}},
    {"INFO", MSG_INFO, 7,
     {{"proto_version", 1}, {"fw_major", 1}, {"fw_minor", 1}, {"fw_patch", 1},
      {"device_id", 4}, {"cpu_hz", 4}, {"timestamp_hz", 4}}},
    {"PULSE", MSG_PULSE, 2, {{"frame_id", 4}, {"width_us", 2}}},
    {"PULSE_BY", MSG_PULSE_BY, 2, {{"frame_id", 4}, {"deadline_us", 4}}},
    {"ACK", MSG_ACK, 2, {{"frame_id", 4}, {"t_us", 4}}},
    {"PING", MSG_PING, 1, {{"token", 4}}},
    {"PONG", MSG_PONG, 3, {{"token", 4}, {"t_rx_us", 4}, {"t_tx_us", 4}}},
    {"PHOTODIODE", MSG_PHOTODIODE, 3, {{"edge", 1}, {"t_us", 4}, {"count", 4}}},
    {"HEARTBEAT", MSG_HEARTBEAT, 6,
     {{"t_us", 4}, {"status", 1}, {"pulses", 4}, {"rx_frames", 4}, {"rx_errors", 2},
      {"tx_dropped", 2}}},
    {"CONFIG", MSG_CONFIG, 6,
     {{"pulse_width_us", 2}, {"polarity", 1}, {"barcode_interval_s", 1},
      {"barcode_bit_ms", 1}, {"heartbeat_ms", 2}, {"host_timeout_ms", 2}}},
    {"CONFIG_ACK", MSG_CONFIG_ACK, 6,
     {{"pulse_width_us", 2}, {"polarity", 1}, {"barcode_interval_s", 1},
      {"barcode_bit_ms", 1}, {"heartbeat_ms", 2}, {"host_timeout_ms", 2}}},
    {"STOP", MSG_STOP, 0, {{0, 0}}},
    {"STOPPED", MSG_STOPPED, 1, {{"t_us", 4}}},
    {"ACK_MASK", MSG_ACK_MASK, 4,
     {{"frame_id", 4}, {"t_us", 4}, {"prev_t_us", 4}, {"fired_before", 4}}},
    {"ERROR", MSG_ERROR, 3, {{"code", 1}, {"ref_type", 1}, {"ref_seq", 1}}},
};

#define NDESCS (sizeof DESCS / sizeof DESCS[0])

const msg_desc_t *msgdesc_by_name(const char *name)
{
    for (unsigned i = 0; i < NDESCS; i++)
        if (strcmp(DESCS[i].name, name) == 0)
            return &DESCS[i];
    return 0;
}

const msg_desc_t *msgdesc_by_type(uint8_t type)
{
    for (unsigned i = 0; i < NDESCS; i++)
        if (DESCS[i].type == type)
            return &DESCS[i];
    return 0;
}

uint8_t msgdesc_body_len(const msg_desc_t *d)
{
    uint8_t n = 0;
    for (uint8_t i = 0; i < d->nfields; i++)
        n = (uint8_t)(n + d->fields[i].size);
    return n;
}
