/* proto.h - wire constants and framing of the vpigeon sync protocol v1
 * (firmware_bridge/PROTOCOL.md, normative). */
#ifndef VPG_PROTO_H
#define VPG_PROTO_H

#include <stdint.h>

#define PROTO_VERSION 1u

/* Section 3: payload = type, seq, body; at most 64 bytes, then CRC (2). */
#define PROTO_PAYLOAD_MAX 64u
#define PROTO_DECODED_MAX (PROTO_PAYLOAD_MAX + 2u)
/* Encoded frames longer than this (delimiter excluded) are overruns. */
#define PROTO_ENCODED_MAX 128u
/* Largest frame this device sends: COBS(66) = 67 bytes + delimiter. */
#define PROTO_WIRE_MAX (PROTO_DECODED_MAX + 2u)

/* Section 4: message types. Host -> device 0x01-0x7F, device -> host 0x80-0xFF. */
enum proto_type {
    MSG_HELLO = 0x01,
    MSG_PULSE = 0x02,
    MSG_PING = 0x03,
    MSG_CONFIG = 0x04,
    MSG_STOP = 0x05,
    MSG_PULSE_BY = 0x06,
    MSG_INFO = 0x81,
    MSG_ACK = 0x82,
    MSG_PONG = 0x83,
    MSG_PHOTODIODE = 0x84,
    MSG_HEARTBEAT = 0x85,
    MSG_CONFIG_ACK = 0x86,
    MSG_STOPPED = 0x87,
    MSG_ACK_MASK = 0x88, /* firmware >= 0.3: replaces ACK */
    MSG_ERROR = 0xEE
};

/* Body lengths in bytes (section 4 table). */
#define BODY_HELLO 0u
#define BODY_INFO 16u
#define BODY_PULSE 6u
#define BODY_ACK 8u /* firmware < 0.3 */
#define BODY_ACK_MASK 16u
#define BODY_PING 4u
#define BODY_PONG 12u
#define BODY_PHOTODIODE 9u
#define BODY_HEARTBEAT 17u
#define BODY_CONFIG 9u
#define BODY_STOP 0u
#define BODY_PULSE_BY 8u
#define BODY_STOPPED 4u
#define BODY_ERROR 3u

/* ERROR.code values (the Python twin: firmware_bridge.messages.ErrorCode). */
enum proto_error {
    ERR_BAD_CRC = 1,
    ERR_BAD_LENGTH = 2,
    ERR_UNKNOWN_TYPE = 3,
    ERR_BAD_ARG = 4,
    ERR_BUSY = 5,
    ERR_OVERRUN = 6,
    ERR_NOT_CONFIGURED = 7,
    ERR_LATE = 8
};

/* HEARTBEAT.status bits. */
enum proto_status {
    STATUS_CONFIGURED = 1u << 0,
    STATUS_PULSE_ACTIVE = 1u << 1,
    STATUS_BARCODE_ACTIVE = 1u << 2,
    STATUS_STOPPED = 1u << 3,
    STATUS_HOST_TIMEOUT = 1u << 4,
    STATUS_RX_OVERRUN = 1u << 5
};

/* Body length of a known type, or -1 for an unknown type. */
int8_t proto_body_len(uint8_t type);

/* Frame a payload (type, seq, body; n <= 64 bytes) for the wire:
 * COBS(payload || crc16_le) || 0x00 into wire (>= n + 4 bytes).
 * Returns the number of wire bytes, delimiter included. */
uint8_t proto_frame(const uint8_t *payload, uint8_t n, uint8_t *wire);

#endif
