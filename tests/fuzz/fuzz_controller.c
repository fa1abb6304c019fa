/*
 * Fuzz harness for the generated controllers. With clang it is a libFuzzer target
 * (-fsanitize=fuzzer,address,undefined); with -DOMR_FUZZ_STANDALONE it has its own
 * main() feeding seeded random buffers (the bounded random driver used without clang).
 *
 * The input is read as a sequence of tagged doubles: raw bit patterns, small realistic
 * values, or special values (NaN, infinities, huge, denormal, the range limit). Every
 * step checks: the status is non-zero exactly when an input is non-finite
 * (OMR_ERR_NONFINITE) or beyond OMR_INPUT_LIMIT (OMR_ERR_RANGE); u is always finite and
 * within +-u_max; a refused step leaves u = 0 and the state byte for byte unchanged.
 */
#include <math.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "omr_pofc.h"
#include "omr_rac.h"

static const double special[] = {0.0, -0.0, 1.0, -1.0, 1e-3, 5e-324, 2.2250738585072014e-308, 1e6, -1e6,
                                 1.0000000001e6, 1e300, -1e300, 1.7976931348623157e308, 0.0, 0.0, 0.0};

typedef struct {
    const uint8_t *data;
    size_t size, pos;
} reader;

static double next_value(reader *r) {
    uint8_t tag;
    double v = 0.0;
    if (r->pos >= r->size) {
        return 0.0;
    }
    tag = r->data[r->pos++];
    switch (tag & 7u) {
    case 0: /* raw bit pattern */
        if (r->pos + sizeof v <= r->size) {
            memcpy(&v, r->data + r->pos, sizeof v);
            r->pos += sizeof v;
        }
        return v;
    case 1: /* special values */
        return special[(tag >> 3) & 15u];
    case 2:
        return (tag & 8u) ? NAN : ((tag & 16u) ? INFINITY : -INFINITY);
    default: { /* small realistic values, in m or rad */
        int16_t k = 0;
        if (r->pos + sizeof k <= r->size) {
            memcpy(&k, r->data + r->pos, sizeof k);
            r->pos += sizeof k;
        }
        return (double)k / 1000.0;
    }
    }
}

static int expected(const double *v, int n) {
    int i, status = OMR_OK;
    for (i = 0; i < n; ++i) {
        if (!isfinite(v[i])) {
            return OMR_ERR_NONFINITE;
        }
        if (fabs(v[i]) > OMR_INPUT_LIMIT) {
            status = OMR_ERR_RANGE;
        }
    }
    return status;
}

static void check(int ok, const char *what) {
    if (!ok) {
        fprintf(stderr, "property violated: %s\n", what);
        abort();
    }
}

static void check_u(const double u[3], double limit, int status) {
    int i;
    for (i = 0; i < 3; ++i) {
        check(isfinite(u[i]), "u finite");
        check(fabs(u[i]) <= limit, "|u| <= u_max");
        check(status == OMR_OK || u[i] == 0.0, "u = 0 after a refused step");
    }
}

int LLVMFuzzerTestOneInput(const uint8_t *data, size_t size);

int LLVMFuzzerTestOneInput(const uint8_t *data, size_t size) {
    omr_pofc c;
    omr_rac r;
    reader in;
    int steps = 0;
    in.data = data;
    in.size = size;
    in.pos = 0;
    omr_pofc_init(&c);
    omr_rac_init(&r);
    while (in.pos < in.size && steps < 256) {
        double v[15], u[3];
        omr_pofc before = c;
        omr_rac rac_before = r;
        int i, status;
        for (i = 0; i < 15; ++i) {
            v[i] = next_value(&in);
        }
        status = omr_pofc_step(&c, v, v + 3, u);
        check(status == expected(v, 6), "POFC status iff non-finite or out of range");
        check_u(u, OMR_POFC_U_MAX, status);
        check(status == OMR_OK || memcmp(&c, &before, sizeof c) == 0, "POFC state unchanged after refusal");
        for (i = 0; i < OMR_POFC_NX; ++i) {
            check(isfinite(c.xhat[i]), "POFC state finite");
        }
        status = omr_rac_step(&r, v, v + 3, v + 6, v + 9, v + 12, u);
        check(status == expected(v, 15), "RAC status iff non-finite or out of range");
        check_u(u, OMR_RAC_U_MAX, status);
        check(status == OMR_OK || memcmp(&r, &rac_before, sizeof r) == 0, "RAC state unchanged after refusal");
        ++steps;
    }
    return 0;
}

#ifdef OMR_FUZZ_STANDALONE
/* Bounded random driver: seeded xorshift buffers of random length, for N executions. */
static uint64_t rng = 0x9E3779B97F4A7C15ull;

static uint64_t xorshift(void) {
    rng ^= rng << 13;
    rng ^= rng >> 7;
    rng ^= rng << 17;
    return rng;
}

int main(int argc, char **argv) {
    long runs = argc > 1 ? atol(argv[1]) : 100000, k;
    static uint8_t buf[4096];
    if (argc > 2) {
        rng ^= (uint64_t)atoll(argv[2]);
    }
    for (k = 0; k < runs; ++k) {
        size_t n = (size_t)(xorshift() % sizeof buf), i;
        for (i = 0; i < n; ++i) {
            buf[i] = (uint8_t)xorshift();
        }
        LLVMFuzzerTestOneInput(buf, n);
    }
    printf("executions: %ld\n", runs);
    return 0;
}
#endif
