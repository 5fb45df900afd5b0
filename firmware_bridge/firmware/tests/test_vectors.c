/* test_vectors.c - the shared vectors (firmware_bridge/vectors/vectors.txt,
 * PROTOCOL.md section 8): every message vector is encoded from its fields and
 * must give the exact wire bytes, and decoding the wire bytes must give the
 * fields back; every reject vector must be discarded for its stated reason. */
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "../src/core/framer.h"
#include "../src/core/le.h"
#include "../src/core/proto.h"
#include "check.h"
#include "msgdesc.h"
#include "tests.h"

#define LINE_MAX_CHARS 4096
#define WIRE_MAX_BYTES 1024

static int parse_hex(const char *s, uint8_t *out, int max)
{
    int n = 0;
    while (*s) {
        while (*s == ' ' || *s == '\t' || *s == '\n' || *s == '\r')
            s++;
        if (!*s)
            break;
        unsigned v;
        if (n >= max || sscanf(s, "%2x", &v) != 1)
            return -1;
        out[n++] = (uint8_t)v;
        s += 2;
    }
    return n;
}

/* Feed wire bytes (after a lone delimiter, so the receiver is in sync). */
static enum framer_result feed(const uint8_t *wire, int n, const uint8_t **p, uint8_t *len)
{
    framer_t f;
    framer_init(&f);
    framer_push(&f, 0, p, len);
    enum framer_result r = FRAMER_MORE;
    for (int i = 0; i < n; i++) {
        r = framer_push(&f, wire[i], p, len);
        if (r != FRAMER_MORE && i != n - 1)
            return FRAMER_MORE; /* a frame ended before the trailing 00 */
    }
    static uint8_t copy[PROTO_ENCODED_MAX];
    if (r == FRAMER_FRAME) {
        memcpy(copy, *p, *len);
        *p = copy;
    }
    return r;
}

static const char *reason_of(enum framer_result r, const uint8_t *p, uint8_t n)
{
    switch (r) {
    case FRAMER_OVERRUN: return "overrun";
    case FRAMER_BAD_COBS: return "cobs";
    case FRAMER_SHORT: return "short";
    case FRAMER_BAD_CRC: return "crc";
    case FRAMER_FRAME: break;
    default: return "?";
    }
    int8_t body = proto_body_len(p[0]);
    if (body < 0)
        return "unknown_type";
    if (n - 2 != body)
        return "bad_length";
    return "accepted";
}

static void check_reject(char *line, const uint8_t *wire, int n)
{
    char name[128], reason[64];
    if (sscanf(line, "!reject %127s %63s", name, reason) != 2) {
        CHECK(!"malformed !reject line");
        return;
    }
    const uint8_t *p = 0;
    uint8_t len = 0;
    enum framer_result r = feed(wire, n, &p, &len);
    const char *got = reason_of(r, p, len);
    if (strcmp(got, reason) != 0)
        fprintf(stderr, "vector %s: expected %s, got %s\n", name, reason, got);
    CHECK(strcmp(got, reason) == 0);
}

static uint32_t field_value(char *fields, const char *key, int *found)
{
    char pat[64];
    snprintf(pat, sizeof pat, " %s=", key);
    char *at = strstr(fields, pat);
    *found = at != 0;
    return at ? (uint32_t)strtoul(at + strlen(pat), 0, 10) : 0u;
}

/* Build the payload of a message line from its fields; returns its length. */
static int build_payload(const msg_desc_t *d, char *fields, uint8_t *payload)
{
    int found;
    payload[0] = d->type;
    payload[1] = (uint8_t)field_value(fields, "seq", &found);
    CHECK(found);
    int off = 2;
    for (uint8_t i = 0; i < d->nfields; i++) {
        uint32_t v = field_value(fields, d->fields[i].name, &found);
        CHECK(found);
        if (d->fields[i].size == 1)
            payload[off] = (uint8_t)v;
        else if (d->fields[i].size == 2)
            le_put_u16(payload + off, (uint16_t)v);
        else
            le_put_u32(payload + off, v);
        off += d->fields[i].size;
    }
    return off;
}

static void check_message(char *line, const uint8_t *wire, int n)
{
    char name[128], type[32];
    if (sscanf(line, "%127s %31s", name, type) != 2) {
        CHECK(!"malformed vector line");
        return;
    }
    const msg_desc_t *d = msgdesc_by_name(type);
    CHECK(d != 0);
    if (!d)
        return;
    CHECK_EQ(msgdesc_body_len(d), proto_body_len(d->type));
    uint8_t payload[PROTO_PAYLOAD_MAX], out[PROTO_WIRE_MAX + 8];
    int plen = build_payload(d, line, payload);
    uint8_t olen = proto_frame(payload, (uint8_t)plen, out);
    int same = olen == n && memcmp(out, wire, (size_t)n) == 0;
    if (!same)
        fprintf(stderr, "vector %s: encoding differs\n", name);
    CHECK(same);
    const uint8_t *p = 0;
    uint8_t len = 0;
    CHECK_EQ(feed(wire, n, &p, &len), FRAMER_FRAME);
    CHECK(len == plen && memcmp(p, payload, (size_t)plen) == 0);
}

int test_vectors(const char *path)
{
    FILE *f = fopen(path, "r");
    if (!f) {
        fprintf(stderr, "cannot open vectors file %s\n", path);
        CHECK(!"vectors file readable");
        return 0;
    }
    static char line[LINE_MAX_CHARS];
    static uint8_t wire[WIRE_MAX_BYTES];
    int count = 0;
    while (fgets(line, sizeof line, f)) {
        if (line[0] == '#' || line[0] == '\n')
            continue;
        char *bar = strchr(line, '|');
        CHECK(bar != 0);
        if (!bar)
            continue;
        *bar = ' ';
        int n = parse_hex(bar + 1, wire, WIRE_MAX_BYTES);
        bar[1] = 0;
        CHECK(n > 0 && wire[n - 1] == 0);
        if (line[0] == '!')
            check_reject(line, wire, n);
        else
            check_message(line, wire, n);
        count++;
    }
    fclose(f);
    CHECK(count >= 13);
    return count;
}
