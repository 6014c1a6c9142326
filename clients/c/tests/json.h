/* json.h: a minimal JSON reader for the tests (order-preserving, exact integers). */
#ifndef RLB_TEST_JSON_H
#define RLB_TEST_JSON_H

#include <stddef.h>
#include <stdint.h>

typedef enum json_kind {
    JSON_NULL,
    JSON_BOOL,
    JSON_INT,
    JSON_FLOAT,
    JSON_STRING,
    JSON_ARRAY,
    JSON_OBJECT
} json_kind;

typedef struct json {
    json_kind kind;
    int boolean;
    int negative; /* JSON_INT: the value is -magnitude when set */
    uint64_t magnitude;
    double number; /* JSON_FLOAT */
    char *text;    /* JSON_STRING, UTF-8, NUL-terminated */
    size_t length;
    size_t count; /* JSON_ARRAY, JSON_OBJECT */
    struct json *items;
    char **keys; /* JSON_OBJECT, in document order */
} json;

/* Parses text; NULL on a syntax error. Free with json_free. */
json *json_parse(const char *text, size_t length);
void json_free(json *value);
const json *json_get(const json *object, const char *key);

#endif
