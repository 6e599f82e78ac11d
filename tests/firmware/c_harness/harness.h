/* Test harness for the generated C codec (firmware_protocol/c/). See harness.c. */
#ifndef PLC_HARNESS_H
#define PLC_HARNESS_H

#include <stddef.h>
#include <stdint.h>

#define HARNESS_MAX_SIGNALS 16

struct harness_message {
    const char *name;          /* DBC message name */
    uint32_t base_id;          /* frame id with node id 0 */
    size_t length;             /* DLC */
    size_t n_signals;
    const char *signals[HARNESS_MAX_SIGNALS]; /* DBC order */
    /* physical values (DBC order) -> packed bytes; returns the length or a negative errno */
    int (*encode)(const double *phys, uint8_t *out, size_t size);
    /* packed bytes -> raw and physical values (DBC order); returns 0 or a negative errno */
    int (*decode)(const uint8_t *in, size_t size, long long *raw, double *phys);
};

/* The per-message table: generated from plc.dbc by tests/test_c_codec.py. */
extern const struct harness_message harness_messages[];
extern const size_t harness_message_count;

#endif
