/* msgdesc.h - field layout of every message (PROTOCOL.md section 4), named
 * as in the shared test vectors; host-side tests only. */
#ifndef VPG_MSGDESC_H
#define VPG_MSGDESC_H

#include <stdint.h>

#define MSGDESC_MAX_FIELDS 8

typedef struct msg_field {
    const char *name;
    uint8_t size; /* 1, 2 or 4 bytes, little-endian */
} msg_field_t;

typedef struct msg_desc {
    const char *name;
    uint8_t type;
    uint8_t nfields;
    msg_field_t fields[MSGDESC_MAX_FIELDS];
} msg_desc_t;

const msg_desc_t *msgdesc_by_name(const char *name);
const msg_desc_t *msgdesc_by_type(uint8_t type);
/* Body length: the sum of the field sizes. */
uint8_t msgdesc_body_len(const msg_desc_t *d);

#endif
