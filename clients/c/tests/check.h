/* check.h: what the C client's test programs share: a check counter and vector lookup. */
#ifndef RLB_TEST_CHECK_H
#define RLB_TEST_CHECK_H

#include "json.h"

extern int checks, failures;

/* Counts a check; prints the failing condition and its line. */
void check(int ok, const char *what, int line);
#define CHECK(condition) check((condition), #condition, __LINE__)

/* The hex of the vector called `name` in a loaded vectors file; exits if there is none. */
const char *vector_hex(const json *file, const char *name);

/* The bytes hex spells, in a malloc'd buffer the caller frees; *size gets their count. */
unsigned char *hex_bytes(const char *hex, size_t *size);

#endif
