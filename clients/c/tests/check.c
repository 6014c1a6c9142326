/* check.c: see check.h. */
#include "check.h"

#include <stdio.h>
#include <stdlib.h>
#include <string.h>

int checks, failures;

void check(int ok, const char *what, int line)
{
    checks++;
    if (!ok) {
        failures++;
        fprintf(stderr, "FAIL line %d: %s\n", line, what);
    }
}

const char *vector_hex(const json *file, const char *name)
{
    const json *vectors = json_get(file, "vectors");
    for (size_t i = 0; i < vectors->count; i++)
        if (strcmp(json_get(&vectors->items[i], "name")->text, name) == 0)
            return json_get(&vectors->items[i], "hex")->text;
    fprintf(stderr, "no vector %s\n", name);
    exit(2);
}

unsigned char *hex_bytes(const char *hex, size_t *size)
{
    *size = strlen(hex) / 2;
    unsigned char *bytes = malloc(*size + 1);
    for (size_t i = 0; bytes != NULL && i < *size; i++) {
        unsigned value;
        sscanf(hex + 2 * i, "%2x", &value);
        bytes[i] = (unsigned char)value;
    }
    return bytes;
}
