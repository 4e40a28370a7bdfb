/* Heap calls counted through the linker's --wrap (-Wl,--wrap=malloc,--wrap=calloc,--wrap=realloc):
 * the C-API tests check that nothing allocates after create. Include in exactly one file. */
#ifndef CSQP_TEST_MALLOC_COUNT_H
#define CSQP_TEST_MALLOC_COUNT_H
#include <stdlib.h>

void *__real_malloc(size_t size);
void *__real_calloc(size_t n, size_t size);
void *__real_realloc(void *p, size_t size);
static long allocations;
void *__wrap_malloc(size_t size) { ++allocations; return __real_malloc(size); }
void *__wrap_calloc(size_t n, size_t size) { ++allocations; return __real_calloc(n, size); }
void *__wrap_realloc(void *p, size_t size) { ++allocations; return __real_realloc(p, size); }

#endif
