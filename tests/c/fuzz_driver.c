/* Runs a libFuzzer harness without libFuzzer (any C compiler, e.g. gcc with ASan + UBSan), so that
 * the corpus is replayed where clang is missing.
 *
 * usage: fuzz_driver SEED RANDOM [FILE...]
 *
 * Replays every FILE, then RANDOM pseudo-random inputs (xorshift seeded by SEED): half fresh
 * random bytes, half a FILE with a few bytes overwritten, inserted or cut off. Prints a summary;
 * a violation aborts inside the harness. With CSQP_FUZZ_SAVE=PATH each input is written to PATH
 * before it runs, so that the one that aborted can be kept as a regression input. */
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "xorshift.h"

int LLVMFuzzerTestOneInput(const uint8_t *data, size_t size);

#define MAX_INPUT 4096

static void save(const uint8_t *data, size_t size)
{
    const char *path = getenv("CSQP_FUZZ_SAVE");
    FILE *file = path ? fopen(path, "wb") : NULL;
    if (file) {
        fwrite(data, 1, size, file);
        fclose(file);
    }
}

static size_t read_file(const char *path, uint8_t *buffer)
{
    FILE *file = fopen(path, "rb");
    size_t size;
    if (!file) {
        fprintf(stderr, "fuzz_driver: cannot open %s\n", path);
        exit(2);
    }
    size = fread(buffer, 1, MAX_INPUT, file);
    fclose(file);
    return size;
}

/* a corpus file with up to 8 byte edits (overwrite, insert, truncate) */
static size_t mutate(uint8_t *buffer, size_t size)
{
    int edits = 1 + (int)(next() % 8), i;
    size_t at;
    for (i = 0; i < edits; ++i) {
        at = size ? (size_t)(next() % size) : 0;
        switch (next() % 3) {
        case 0:
            if (size)
                buffer[at] = (uint8_t)next();
            break;
        case 1:
            if (size < MAX_INPUT) {
                memmove(buffer + at + 1, buffer + at, size - at);
                buffer[at] = (uint8_t)next(), ++size;
            }
            break;
        default:
            size = at;
            break;
        }
    }
    return size;
}

int main(int argc, char **argv)
{
    static uint8_t buffer[MAX_INPUT];
    long random_inputs, i;
    size_t size, k;
    int files = argc - 3, f;
    if (argc < 3) {
        fprintf(stderr, "usage: fuzz_driver SEED RANDOM [FILE...]\n");
        return 2;
    }
    state = strtoull(argv[1], NULL, 10) * 2654435761u + 88172645463325252ull;
    random_inputs = strtol(argv[2], NULL, 10);
    for (f = 0; f < files; ++f) {
        size = read_file(argv[3 + f], buffer);
        save(buffer, size);
        LLVMFuzzerTestOneInput(buffer, size);
    }
    for (i = 0; i < random_inputs; ++i) {
        if (files > 0 && next() % 2) {
            size = mutate(buffer, read_file(argv[3 + (int)(next() % (uint64_t)files)], buffer));
        } else {
            size = (size_t)(next() % 512);
            for (k = 0; k < size; ++k)
                buffer[k] = (uint8_t)next();
        }
        save(buffer, size);
        LLVMFuzzerTestOneInput(buffer, size);
    }
    printf("ok %d files, %ld random inputs, seed %s\n", files, random_inputs, argv[1]);
    return 0;
}
