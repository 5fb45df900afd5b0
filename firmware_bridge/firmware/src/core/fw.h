/* fw.h - the portable core of the sync device: message handling, pulse and
 * barcode scheduling, heartbeat, host timeout and counters (PROTOCOL.md).
 * No hardware access: it talks to the board through hal.h. No dynamic
 * allocation: one fw_t holds all state. */
#ifndef VPG_FW_H
#define VPG_FW_H

#include <stdint.h>

#include "../hal.h"
#include "framer.h"
#include "proto.h"

/* 0.2: PULSE_BY, ERROR LATE, PULSE refusals not rate limited.
 * 0.2.1: ACK sent once the leading edge happened, not when scheduled. */
#define FW_VERSION_MAJOR 0u
#define FW_VERSION_MINOR 3u /* 0.3: ACK_MASK replaces ACK: each acknowledgement records which of the 32 previous frame ids produced an edge */
#define FW_VERSION_PATCH 2u /* 0.3.1: each refusal is followed by the latest ACK_MASK again; 0.3.2 (AVR): an edge made in software after a missed compare match no longer glitches back for a few cycles */

#define FW_PULSE_MIN_US 10u
#define FW_PULSE_MAX_US 60000u
#define FW_PULSE_GAP_US 10u      /* queued pulse starts this long after the previous ends */
#define FW_PULSE_QUEUE 4u        /* pulses waiting behind the active one */
#define FW_ACK_RING (FW_PULSE_QUEUE + 1u) /* scheduled pulses whose leading edge (and ACK_MASK) is to come */
#define FW_ERROR_SPACING_US 100000u /* at most 10 ERROR replies per second */
#define FW_RX_BYTES_PER_POLL 96u

typedef struct fw_config {
    uint16_t pulse_width_us;
    uint8_t polarity;           /* 0 active high, 1 active low */
    uint8_t barcode_interval_s; /* 0 = no barcodes */
    uint8_t barcode_bit_ms;
    uint16_t heartbeat_ms;      /* 0 = no heartbeats */
    uint16_t host_timeout_ms;   /* 0 = never */
} fw_config_t;

typedef struct fw_counters {
    uint32_t pulses;        /* frame pulses whose leading edge was produced */
    uint32_t rx_frames;     /* good frames received */
    uint16_t rx_errors;     /* frames discarded (partial, overrun, COBS, short, CRC, type, length) */
    uint16_t tx_dropped;    /* replies dropped: transmit buffer full */
    uint32_t rx_lost;       /* host messages missing by sequence number */
    uint32_t rx_duplicates; /* repeats of the previous host seq (ignored) */
    uint32_t errors_suppressed; /* ERROR replies not sent (rate limit) */
    uint32_t pulses_late;       /* PULSE_BY refused: the edge could not start by its deadline */
    uint32_t host_timeouts;
} fw_counters_t;

typedef struct fw {
    fw_config_t cfg;
    fw_counters_t n;
    framer_t rx;
    uint8_t flags;          /* sticky STATUS_CONFIGURED/STOPPED/HOST_TIMEOUT/RX_OVERRUN */
    uint8_t tx_seq;
    uint8_t rx_last_seq;
    uint8_t rx_seq_valid;
    uint8_t barcode_active;
    uint8_t frames_outstanding; /* frame pulses whose trailing edge has not happened */
    uint32_t last_rx_us;
    uint32_t next_heartbeat_us;
    uint32_t next_barcode_us;
    uint32_t last_error_us;
    uint32_t out_pushed;    /* edges pushed to the board */
    uint32_t out_done;      /* edges accounted as produced */
    uint32_t out_tail_us;   /* time of the last pushed edge */
    uint8_t edge_kind[HAL_OUT_DEPTH];
    uint32_t ack_frame[FW_ACK_RING]; /* frame ids of the pulses scheduled, oldest at ack_head */
    uint32_t ack_t_us[FW_ACK_RING];  /* their leading edges' device times */
    uint8_t ack_head, ack_count;
    /* Fired-frame history for ACK_MASK (since boot: fw_init clears it; STOP,
     * host timeout and the safe state keep it). */
    uint8_t hist_valid;      /* 0 until the first leading edge since boot */
    uint32_t hist_frame;     /* frame id of the latest leading edge */
    uint32_t hist_mask;      /* its ACK_MASK.fired_before */
    uint32_t hist_t_us;      /* its leading edge's device time */
    uint32_t hist_prev_t_us; /* its ACK_MASK.prev_t_us (repeated at HEARTBEATs) */
    uint8_t hb_pulse_seen;   /* a PULSE / PULSE_BY arrived since the previous HEARTBEAT */
    uint8_t payload[PROTO_PAYLOAD_MAX];
    uint8_t wire[PROTO_WIRE_MAX];
} fw_t;

/* Power-on state: defaults of PROTOCOL.md section 4, output inactive. */
void fw_init(fw_t *fw);

/* One pass of the main loop: received bytes, produced edges, photodiode
 * events, barcode, heartbeat, host timeout. Call it whenever the board
 * signals work (or periodically). */
void fw_poll(fw_t *fw);

/* HEARTBEAT.status as it would be sent now. */
uint8_t fw_status(const fw_t *fw);

#endif
