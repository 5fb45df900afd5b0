/* framer.c - frame accumulator with resync (see framer.h). */
#include "framer.h"

#include "cobs.h"
#include "crc16.h"
#include "le.h"

void framer_init(framer_t *f)
{
    f->len = 0;
    f->synced = 0;
    f->overrun = 0;
}

static enum framer_result framer_finish(framer_t *f, const uint8_t **payload, uint8_t *n)
{
    uint8_t len = f->len;
    uint8_t overrun = f->overrun;
    f->len = 0;
    f->overrun = 0;
    if (!f->synced) {
        f->synced = 1;
        return len ? FRAMER_PARTIAL : FRAMER_EMPTY;
    }
    if (overrun)
        return FRAMER_OVERRUN;
    if (len == 0)
        return FRAMER_EMPTY;
    int16_t dec = cobs_decode(f->buf, len, f->buf);
    if (dec < 0)
        return FRAMER_BAD_COBS;
    if (dec < 4)
        return FRAMER_SHORT;
    uint8_t body = (uint8_t)(dec - 2);
    if (crc16_update(CRC16_INIT, f->buf, body) != le_get_u16(f->buf + body))
        return FRAMER_BAD_CRC;
    *payload = f->buf;
    *n = body;
    return FRAMER_FRAME;
}

enum framer_result framer_push(framer_t *f, uint8_t byte, const uint8_t **payload,
                               uint8_t *n)
{
    if (byte == 0)
        return framer_finish(f, payload, n);
    if (f->len < PROTO_ENCODED_MAX)
        f->buf[f->len++] = byte;
    else
        f->overrun = 1;
    return FRAMER_MORE;
}
