/* A xorshift64 generator for the C-API fuzz programs: reproducible from a seed, no libc state.
 * Seed by assigning `state` (non-zero). */
#ifndef CSQP_TESTS_XORSHIFT_H
#define CSQP_TESTS_XORSHIFT_H

#include <stdint.h>

static uint64_t state;
static uint64_t next(void)
{
    state ^= state << 13;
    state ^= state >> 7;
    state ^= state << 17;
    return state;
}

#endif
