/*
 * Drives the generated C codec from a line protocol on stdin, one answer line per request line:
 *
 *   V                       -> "V <major> <minor> <dbc hash, 8 hex digits> <node-id mask>" from
 *                              plc_protocol_ids.h
 *   L                       -> one line per message: "M <name> <base id> <dlc> <signal>..."
 *                              then "END"
 *   E <name> <v1> ... <vn>  -> "OK <hex>" (physical values in DBC signal order, encoded with the
 *                              generated *_encode functions, packed with *_pack) or "ERR <reason>"
 *   D <name> <hex>          -> "OK <raw1> ... <rawn> | <phys1> ... <physn>" (unpacked with *_unpack,
 *                              physical values from *_decode, printed with %.17g) or "ERR <reason>"
 *
 * tests/test_c_codec.py compiles this with firmware_protocol/c/plc.c and a generated table.
 */
#define _POSIX_C_SOURCE 200809L /* strtok_r */

#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "harness.h"
#include "plc_protocol_ids.h"

#define LINE_MAX_CHARS 4096

static const struct harness_message *find(const char *name)
{
    for (size_t i = 0; i < harness_message_count; i++) {
        if (strcmp(harness_messages[i].name, name) == 0) {
            return &harness_messages[i];
        }
    }
    return NULL;
}

static int hex_nibble(char c)
{
    if (c >= '0' && c <= '9') return c - '0';
    if (c >= 'a' && c <= 'f') return c - 'a' + 10;
    if (c >= 'A' && c <= 'F') return c - 'A' + 10;
    return -1;
}

static void do_list(void)
{
    for (size_t i = 0; i < harness_message_count; i++) {
        const struct harness_message *m = &harness_messages[i];
        printf("M %s 0x%03X %zu", m->name, (unsigned)m->base_id, m->length);
        for (size_t s = 0; s < m->n_signals; s++) {
            printf(" %s", m->signals[s]);
        }
        printf("\n");
    }
    printf("END\n");
}

static void do_encode(char *rest)
{
    char *save = NULL;
    char *name = strtok_r(rest, " \t\n", &save);
    const struct harness_message *m = name ? find(name) : NULL;
    if (m == NULL) {
        printf("ERR unknown message\n");
        return;
    }
    double phys[HARNESS_MAX_SIGNALS];
    for (size_t s = 0; s < m->n_signals; s++) {
        char *tok = strtok_r(NULL, " \t\n", &save);
        char *end = NULL;
        if (tok == NULL) {
            printf("ERR too few values\n");
            return;
        }
        phys[s] = strtod(tok, &end);
        if (end == tok || *end != '\0') {
            printf("ERR bad value %s\n", tok);
            return;
        }
    }
    if (strtok_r(NULL, " \t\n", &save) != NULL) {
        printf("ERR too many values\n");
        return;
    }
    uint8_t out[64];
    int n = m->encode(phys, out, sizeof out);
    if (n < 0) {
        printf("ERR pack %d\n", n);
        return;
    }
    printf("OK ");
    for (int i = 0; i < n; i++) {
        printf("%02x", out[i]);
    }
    printf("\n");
}

static void do_decode(char *rest)
{
    char *save = NULL;
    char *name = strtok_r(rest, " \t\n", &save);
    const struct harness_message *m = name ? find(name) : NULL;
    if (m == NULL) {
        printf("ERR unknown message\n");
        return;
    }
    char *hex = strtok_r(NULL, " \t\n", &save);
    uint8_t in[64];
    size_t n = 0;
    if (hex != NULL && strcmp(hex, "-") != 0) { /* "-" is the empty payload */
        size_t len = strlen(hex);
        if (len % 2 != 0 || len / 2 > sizeof in) {
            printf("ERR bad hex\n");
            return;
        }
        for (size_t i = 0; i < len / 2; i++) {
            int hi = hex_nibble(hex[2 * i]);
            int lo = hex_nibble(hex[2 * i + 1]);
            if (hi < 0 || lo < 0) {
                printf("ERR bad hex\n");
                return;
            }
            in[i] = (uint8_t)(hi * 16 + lo);
        }
        n = len / 2;
    }
    long long raw[HARNESS_MAX_SIGNALS];
    double phys[HARNESS_MAX_SIGNALS];
    int rc = m->decode(in, n, raw, phys);
    if (rc != 0) {
        printf("ERR unpack %d\n", rc);
        return;
    }
    printf("OK");
    for (size_t s = 0; s < m->n_signals; s++) {
        printf(" %lld", raw[s]);
    }
    printf(" |");
    for (size_t s = 0; s < m->n_signals; s++) {
        printf(" %.17g", phys[s]);
    }
    printf("\n");
}

int main(void)
{
    char line[LINE_MAX_CHARS];
    while (fgets(line, sizeof line, stdin) != NULL) {
        switch (line[0]) {
        case 'V':
            printf("V %u %u %08x %u\n", (unsigned)PLC_PROTOCOL_VERSION_MAJOR, (unsigned)PLC_PROTOCOL_VERSION_MINOR,
                   (unsigned)PLC_DBC_HASH, (unsigned)PLC_NODE_ID_MASK);
            break;
        case 'L':
            do_list();
            break;
        case 'E':
            do_encode(line + 1);
            break;
        case 'D':
            do_decode(line + 1);
            break;
        default:
            printf("ERR unknown request\n");
            break;
        }
    }
    return 0;
}
