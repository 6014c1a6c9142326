/* json.c: the tests' JSON reader. Only what the vector files use, checked strictly. */
#include "json.h"

#include <stdlib.h>
#include <string.h>

typedef struct reader {
    const char *at, *end;
    int depth;
} reader;

static int parse_value(reader *in, json *out);

static void skip_space(reader *in)
{
    while (in->at < in->end && strchr(" \t\r\n", *in->at) != NULL && *in->at != '\0')
        in->at++;
}

static int take(reader *in, char c)
{
    skip_space(in);
    if (in->at < in->end && *in->at == c) {
        in->at++;
        return 1;
    }
    return 0;
}

static int literal(reader *in, const char *word)
{
    size_t length = strlen(word);
    if ((size_t)(in->end - in->at) < length || memcmp(in->at, word, length) != 0)
        return 0;
    in->at += length;
    return 1;
}

static int hex4(reader *in, unsigned *out)
{
    *out = 0;
    for (int i = 0; i < 4; i++, in->at++) {
        if (in->at >= in->end)
            return 0;
        char c = *in->at;
        unsigned digit = c >= '0' && c <= '9'   ? (unsigned)(c - '0')
                         : c >= 'a' && c <= 'f' ? (unsigned)(c - 'a' + 10)
                         : c >= 'A' && c <= 'F' ? (unsigned)(c - 'A' + 10)
                                                : 16u;
        if (digit == 16)
            return 0;
        *out = *out * 16 + digit;
    }
    return 1;
}

static size_t put_utf8(char *out, unsigned code)
{
    if (code < 0x80) {
        out[0] = (char)code;
        return 1;
    }
    if (code < 0x800) {
        out[0] = (char)(0xc0 | code >> 6);
        out[1] = (char)(0x80 | (code & 0x3f));
        return 2;
    }
    if (code < 0x10000) {
        out[0] = (char)(0xe0 | code >> 12);
        out[1] = (char)(0x80 | ((code >> 6) & 0x3f));
        out[2] = (char)(0x80 | (code & 0x3f));
        return 3;
    }
    out[0] = (char)(0xf0 | code >> 18);
    out[1] = (char)(0x80 | ((code >> 12) & 0x3f));
    out[2] = (char)(0x80 | ((code >> 6) & 0x3f));
    out[3] = (char)(0x80 | (code & 0x3f));
    return 4;
}

/* The decoded text is never longer than its escaped form. */
static int parse_string(reader *in, char **text, size_t *length)
{
    if (!take(in, '"'))
        return 0;
    char *out = malloc((size_t)(in->end - in->at) + 1);
    size_t size = 0;
    if (out == NULL)
        return 0;
    while (in->at < in->end && *in->at != '"') {
        char c = *in->at++;
        if (c != '\\') {
            out[size++] = c;
            continue;
        }
        if (in->at >= in->end)
            break;
        c = *in->at++;
        const char *plain = strchr("\"\\/bfnrt", c);
        if (plain != NULL && c != '\0') {
            out[size++] = "\"\\/\b\f\n\r\t"[plain - "\"\\/bfnrt"];
            continue;
        }
        unsigned code, low;
        if (c != 'u' || !hex4(in, &code))
            break;
        if (code >= 0xd800 && code < 0xdc00) { /* a surrogate pair */
            if (!literal(in, "\\u") || !hex4(in, &low) || low < 0xdc00 || low >= 0xe000)
                break;
            code = 0x10000 + ((code - 0xd800) << 10) + (low - 0xdc00);
        }
        size += put_utf8(out + size, code);
    }
    if (in->at >= in->end) {
        free(out);
        return 0;
    }
    in->at++;
    out[size] = '\0';
    *text = out;
    *length = size;
    return 1;
}

static int parse_number(reader *in, json *out)
{
    const char *start = in->at;
    int negative = in->at < in->end && *in->at == '-';
    in->at += negative;
    uint64_t magnitude = 0;
    int overflow = 0, digits = 0;
    while (in->at < in->end && *in->at >= '0' && *in->at <= '9') {
        overflow |= __builtin_mul_overflow(magnitude, 10, &magnitude);
        overflow |= __builtin_add_overflow(magnitude, (uint64_t)(*in->at - '0'), &magnitude);
        in->at++;
        digits++;
    }
    if (digits == 0)
        return 0;
    if (in->at < in->end && strchr(".eE", *in->at) != NULL && *in->at != '\0') {
        while (in->at < in->end && strchr("0123456789.eE+-", *in->at) != NULL && *in->at != '\0')
            in->at++;
        char buffer[64];
        size_t size = (size_t)(in->at - start);
        if (size >= sizeof buffer)
            return 0;
        memcpy(buffer, start, size);
        buffer[size] = '\0';
        out->kind = JSON_FLOAT;
        out->number = strtod(buffer, NULL);
        return 1;
    }
    if (overflow || (negative && magnitude > (uint64_t)1 << 63))
        return 0;
    out->kind = JSON_INT;
    out->negative = negative && magnitude != 0;
    out->magnitude = magnitude;
    return 1;
}

/* Arrays and objects grow their item list one by one. */
static json *grow(json *out)
{
    json *items = realloc(out->items, (out->count + 1) * sizeof *items);
    if (items == NULL)
        return NULL;
    out->items = items;
    memset(&items[out->count], 0, sizeof *items);
    return &items[out->count];
}

static int parse_container(reader *in, json *out, char close)
{
    int object = close == '}';
    out->kind = object ? JSON_OBJECT : JSON_ARRAY;
    if (take(in, close))
        return 1;
    do {
        char *key = NULL;
        size_t key_length;
        if (object) {
            if (!parse_string(in, &key, &key_length) || !take(in, ':')) {
                free(key);
                return 0;
            }
            char **keys = realloc(out->keys, (out->count + 1) * sizeof *keys);
            if (keys == NULL) {
                free(key);
                return 0;
            }
            out->keys = keys;
            keys[out->count] = key;
        }
        json *item = grow(out);
        if (item == NULL)
            return 0;
        out->count++; /* counted before parsing, so json_free sees a half-built item */
        if (!parse_value(in, item))
            return 0;
    } while (take(in, ','));
    return take(in, close);
}

static int parse_value(reader *in, json *out)
{
    skip_space(in);
    if (in->at >= in->end || ++in->depth > 64)
        return 0;
    int ok;
    char c = *in->at;
    if (c == '{' || c == '[') {
        in->at++;
        ok = parse_container(in, out, c == '{' ? '}' : ']');
    } else if (c == '"') {
        out->kind = JSON_STRING;
        ok = parse_string(in, &out->text, &out->length);
    } else if (literal(in, "null")) {
        out->kind = JSON_NULL;
        ok = 1;
    } else if (literal(in, "true")) {
        out->kind = JSON_BOOL;
        out->boolean = 1;
        ok = 1;
    } else if (literal(in, "false")) {
        out->kind = JSON_BOOL;
        ok = 1;
    } else {
        ok = parse_number(in, out);
    }
    in->depth--;
    return ok;
}

static void free_contents(json *value)
{
    for (size_t i = 0; i < value->count; i++) {
        free_contents(&value->items[i]);
        if (value->keys != NULL)
            free(value->keys[i]);
    }
    free(value->items);
    free(value->keys);
    free(value->text);
}

void json_free(json *value)
{
    if (value != NULL) {
        free_contents(value);
        free(value);
    }
}

json *json_parse(const char *text, size_t length)
{
    reader in = {text, text + length, 0};
    json *value = calloc(1, sizeof *value);
    if (value == NULL)
        return NULL;
    int ok = parse_value(&in, value);
    skip_space(&in);
    if (!ok || in.at != in.end) {
        json_free(value);
        return NULL;
    }
    return value;
}

const json *json_get(const json *object, const char *key)
{
    if (object == NULL || object->kind != JSON_OBJECT)
        return NULL;
    for (size_t i = 0; i < object->count; i++)
        if (strcmp(object->keys[i], key) == 0)
            return &object->items[i];
    return NULL;
}
