/* framer.h - receive side of the framing: accumulate bytes up to a 0x00
 * delimiter, then check overrun, COBS, length >= 4, CRC (PROTOCOL.md section
 * 3, checks in that order). Type and body length are checked by the caller.
 * Resynchronises on the next delimiter after any error. */
#ifndef VPG_FRAMER_H
#define VPG_FRAMER_H

#include <stdint.h>

#include "proto.h"

enum framer_result {
    FRAMER_MORE = 0,     /* byte taken, frame not complete */
    FRAMER_FRAME,        /* a payload with a good CRC is ready */
    FRAMER_EMPTY,        /* lone delimiter: ignored, not counted */
    FRAMER_PARTIAL,      /* bytes before the first delimiter after start-up */
    FRAMER_OVERRUN,      /* more than PROTO_ENCODED_MAX encoded bytes */
    FRAMER_BAD_COBS,
    FRAMER_SHORT,        /* fewer than 4 decoded bytes */
    FRAMER_BAD_CRC
};

typedef struct framer {
    uint8_t buf[PROTO_ENCODED_MAX]; /* encoded bytes, then the decoded frame */
    uint8_t len;                    /* encoded bytes held */
    uint8_t synced;                 /* a delimiter has been seen */
    uint8_t overrun;                /* current frame exceeded the buffer */
} framer_t;

void framer_init(framer_t *f);

/* Feed one received byte. On FRAMER_FRAME, *payload points into f->buf at
 * the payload (type, seq, body) and *n is its length (CRC stripped); both
 * stay valid until the next call. */
enum framer_result framer_push(framer_t *f, uint8_t byte, const uint8_t **payload,
                               uint8_t *n);

#endif
