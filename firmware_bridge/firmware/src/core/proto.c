/* proto.c - body-length table and frame encoding (PROTOCOL.md sections 3-4). */
#include "proto.h"

#include "cobs.h"
#include "crc16.h"
#include "le.h"

int8_t proto_body_len(uint8_t type)
{
    switch (type) {
    case MSG_HELLO: return BODY_HELLO;
    case MSG_PULSE: return BODY_PULSE;
    case MSG_PING: return BODY_PING;
    case MSG_CONFIG: return BODY_CONFIG;
    case MSG_STOP: return BODY_STOP;
    case MSG_PULSE_BY: return BODY_PULSE_BY;
    case MSG_INFO: return BODY_INFO;
    case MSG_ACK: return BODY_ACK;
    case MSG_PONG: return BODY_PONG;
    case MSG_PHOTODIODE: return BODY_PHOTODIODE;
    case MSG_HEARTBEAT: return BODY_HEARTBEAT;
    case MSG_CONFIG_ACK: return BODY_CONFIG;
    case MSG_STOPPED: return BODY_STOPPED;
    case MSG_ACK_MASK: return BODY_ACK_MASK;
    case MSG_ERROR: return BODY_ERROR;
    default: return -1;
    }
}

uint8_t proto_frame(const uint8_t *payload, uint8_t n, uint8_t *wire)
{
    uint8_t raw[PROTO_DECODED_MAX];
    for (uint8_t i = 0; i < n; i++)
        raw[i] = payload[i];
    le_put_u16(raw + n, crc16_update(CRC16_INIT, payload, n));
    uint8_t len = cobs_encode(raw, (uint8_t)(n + 2u), wire);
    wire[len++] = 0;
    return len;
}
