/* codec.c: messages to and from msgpack (SPEC.md 3), the ndarray extension (3.2). */
#include <math.h>
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "internal.h"

rlb_error rlb_fail(rlb_failure *failure, rlb_error code, int fatal, const char *format, ...)
{
    va_list arguments;
    failure->code = code;
    failure->fatal = fatal;
    failure->wire_code[0] = '\0';
    va_start(arguments, format);
    vsnprintf(failure->message, sizeof failure->message, format, arguments);
    va_end(arguments);
    return code;
}

/* ---- arrays ---- */

static const size_t ITEM_SIZES[] = {0, 1, 1, 1, 2, 2, 4, 4, 8, 8, 4, 8};

size_t rlb_dtype_size(rlb_dtype dtype)
{
    return (dtype >= RLB_BOOL && dtype <= RLB_FLOAT64) ? ITEM_SIZES[dtype] : 0;
}

size_t rlb_array_count(const rlb_array *array)
{
    size_t count = 1;
    for (uint32_t axis = 0; axis < array->ndim; axis++)
        count *= array->shape[axis];
    return count;
}

/* memcpy, not a cast: arrays parsed in place may be unaligned. */
#define RETURN_ELEMENT(type)                                                                       \
    do {                                                                                           \
        type element;                                                                              \
        memcpy(&element, (const char *)array->data + i * sizeof element, sizeof element);          \
        return element;                                                                            \
    } while (0)

double rlb_array_f64(const rlb_array *array, size_t i)
{
    switch (array->dtype) {
    case RLB_FLOAT32: RETURN_ELEMENT(float);
    case RLB_FLOAT64: RETURN_ELEMENT(double);
    case RLB_UINT64: RETURN_ELEMENT(uint64_t);
    default: return (double)rlb_array_i64(array, i);
    }
}

int64_t rlb_array_i64(const rlb_array *array, size_t i)
{
    switch (array->dtype) {
    case RLB_BOOL:
    case RLB_UINT8: RETURN_ELEMENT(uint8_t);
    case RLB_INT8: RETURN_ELEMENT(int8_t);
    case RLB_INT16: RETURN_ELEMENT(int16_t);
    case RLB_UINT16: RETURN_ELEMENT(uint16_t);
    case RLB_INT32: RETURN_ELEMENT(int32_t);
    case RLB_UINT32: RETURN_ELEMENT(uint32_t);
    case RLB_INT64: RETURN_ELEMENT(int64_t);
    case RLB_UINT64: RETURN_ELEMENT(uint64_t);
    case RLB_FLOAT32:
    case RLB_FLOAT64: return (int64_t)rlb_array_f64(array, i);
    }
    return 0;
}

static size_t data_offset(uint32_t ndim)
{
    return (4 + 4 * (size_t)ndim + 7) & ~(size_t)7;
}

rlb_error rlb_ndarray_parse(const char *payload, size_t size, rlb_array *out, const char **why)
{
    const unsigned char *bytes = (const unsigned char *)payload;
    if (size < 4) {
        *why = "ndarray extension shorter than its 4-byte header";
        return RLB_ERR_MALFORMED_MESSAGE;
    }
    size_t item_size = rlb_dtype_size((rlb_dtype)bytes[0]);
    uint32_t ndim = bytes[1];
    if (item_size == 0) {
        *why = "unknown ndarray dtype code";
        return RLB_ERR_MALFORMED_MESSAGE;
    }
    if (ndim > RLB_MAX_NDIM || bytes[2] != 0 || bytes[3] != 0) {
        *why = "ndarray header has ndim > 32 or non-zero reserved bytes";
        return RLB_ERR_MALFORMED_MESSAGE;
    }
    size_t offset = data_offset(ndim);
    if (size < offset) {
        *why = "ndarray extension shorter than its shape";
        return RLB_ERR_MALFORMED_MESSAGE;
    }
    for (size_t i = 4 + 4 * (size_t)ndim; i < offset; i++) {
        if (bytes[i] != 0) {
            *why = "ndarray header padding is not zero";
            return RLB_ERR_MALFORMED_MESSAGE;
        }
    }
    /* itemsize times the non-zero dimensions must stay below 2^63, even when a zero one
       leaves no elements (SPEC 3.2); the data then holds count * itemsize bytes. */
    int has_zero = 0, overflow = 0;
    size_t bytes_of_nonzero = item_size;
    for (uint32_t axis = 0; axis < ndim; axis++) {
        uint32_t length;
        memcpy(&length, bytes + 4 + 4 * axis, 4);
        out->shape[axis] = length;
        if (length == 0)
            has_zero = 1;
        else
            overflow |= __builtin_mul_overflow(bytes_of_nonzero, (size_t)length, &bytes_of_nonzero);
    }
    if (overflow || bytes_of_nonzero > (size_t)INT64_MAX) {
        *why = "ndarray shape is too large for any machine";
        return RLB_ERR_MALFORMED_MESSAGE;
    }
    size_t data_size = has_zero ? 0 : bytes_of_nonzero;
    if (size - offset != data_size) {
        *why = "ndarray data length does not match its shape and dtype";
        return RLB_ERR_MALFORMED_MESSAGE;
    }
    if (bytes[0] == RLB_BOOL) {
        for (size_t i = 0; i < data_size; i++) {
            if (bytes[offset + i] > 1) {
                *why = "bool ndarray elements must be 0 or 1";
                return RLB_ERR_MALFORMED_MESSAGE;
            }
        }
    }
    out->dtype = (rlb_dtype)bytes[0];
    out->ndim = ndim;
    out->data = (void *)(payload + offset);
    return RLB_OK;
}

int rlb_pack_ndarray(msgpack_packer *packer, const rlb_array *array)
{
    unsigned char header[4 + 4 * RLB_MAX_NDIM + 4] = {0};
    size_t offset = data_offset(array->ndim);
    size_t data_size = rlb_array_count(array) * rlb_dtype_size(array->dtype);
    header[0] = (unsigned char)array->dtype;
    header[1] = (unsigned char)array->ndim;
    memcpy(header + 4, array->shape, 4 * (size_t)array->ndim);
    int status = msgpack_pack_ext(packer, offset + data_size, RLB_NDARRAY_EXT);
    status |= msgpack_pack_ext_body(packer, header, offset);
    if (data_size > 0)
        status |= msgpack_pack_ext_body(packer, array->data, data_size);
    return status;
}

/* ---- decoding ---- */

int rlb_is_str(const msgpack_object *object, const char *text)
{
    size_t length = strlen(text);
    return object->type == MSGPACK_OBJECT_STR && object->via.str.size == length
           && memcmp(object->via.str.ptr, text, length) == 0;
}

const msgpack_object *rlb_map_get(const msgpack_object *map, const char *key)
{
    if (map->type != MSGPACK_OBJECT_MAP)
        return NULL;
    for (uint32_t i = 0; i < map->via.map.size; i++) {
        if (rlb_is_str(&map->via.map.ptr[i].key, key))
            return &map->via.map.ptr[i].val;
    }
    return NULL;
}

static int str_order(const msgpack_object_str *a, const msgpack_object_str *b)
{
    size_t shorter = a->size < b->size ? a->size : b->size;
    int order = shorter ? memcmp(a->ptr, b->ptr, shorter) : 0;
    return order ? order : (a->size > b->size) - (a->size < b->size);
}

static int compare_str(const void *left, const void *right)
{
    return str_order(*(const msgpack_object_str *const *)left,
                     *(const msgpack_object_str *const *)right);
}

static const char NO_MEMORY[] = "out of memory";

/* Map keys are all str here; small maps are checked pairwise, large ones sorted. */
static const char *duplicate_key(const msgpack_object_map *map)
{
    if (map->size <= 16) {
        for (uint32_t i = 0; i < map->size; i++)
            for (uint32_t j = 0; j < i; j++)
                if (str_order(&map->ptr[i].key.via.str, &map->ptr[j].key.via.str) == 0)
                    return "map keys must be distinct";
        return NULL;
    }
    const msgpack_object_str **keys = malloc(map->size * sizeof *keys);
    if (keys == NULL)
        return NO_MEMORY;
    for (uint32_t i = 0; i < map->size; i++)
        keys[i] = &map->ptr[i].key.via.str;
    qsort(keys, map->size, sizeof *keys, compare_str);
    const char *why = NULL;
    for (uint32_t i = 1; i < map->size && why == NULL; i++)
        if (compare_str(&keys[i - 1], &keys[i]) == 0)
            why = "map keys must be distinct";
    free(keys);
    return why;
}

/* NULL if the value obeys the message rules, else why not. Depth is bounded by msgpack-c. */
static const char *invalid_part(const msgpack_object *object)
{
    const char *why = NULL;
    rlb_array array;
    switch (object->type) {
    case MSGPACK_OBJECT_ARRAY:
        for (uint32_t i = 0; i < object->via.array.size && why == NULL; i++)
            why = invalid_part(&object->via.array.ptr[i]);
        return why;
    case MSGPACK_OBJECT_MAP:
        for (uint32_t i = 0; i < object->via.map.size; i++)
            if (object->via.map.ptr[i].key.type != MSGPACK_OBJECT_STR)
                return "map keys must be str";
        why = duplicate_key(&object->via.map);
        for (uint32_t i = 0; i < object->via.map.size && why == NULL; i++)
            why = invalid_part(&object->via.map.ptr[i].val);
        return why;
    case MSGPACK_OBJECT_EXT:
        if (object->via.ext.type == RLB_NDARRAY_EXT)
            rlb_ndarray_parse(object->via.ext.ptr, object->via.ext.size, &array, &why);
        return why;
    default: return NULL;
    }
}

rlb_error rlb_decode_message(const char *body, size_t size, msgpack_unpacked *out,
                             rlb_failure *failure)
{
    size_t offset = 0;
    msgpack_unpack_return status = msgpack_unpack_next(out, body, size, &offset);
    if (status == MSGPACK_UNPACK_NOMEM_ERROR)
        return rlb_fail(failure, RLB_ERR_NOMEM, 0, "out of memory decoding a message");
    if (status != MSGPACK_UNPACK_SUCCESS && status != MSGPACK_UNPACK_EXTRA_BYTES)
        return rlb_fail(failure, RLB_ERR_MALFORMED_MESSAGE, 0,
                        "the reply is not one complete msgpack value");
    if (offset != size)
        return rlb_fail(failure, RLB_ERR_MALFORMED_MESSAGE, 0,
                        "the reply has bytes after its msgpack value");
    const msgpack_object *root = &out->data;
    if (root->type != MSGPACK_OBJECT_MAP)
        return rlb_fail(failure, RLB_ERR_MALFORMED_MESSAGE, 0, "a message must be a msgpack map");
    const char *why = invalid_part(root);
    if (why == NO_MEMORY)
        return rlb_fail(failure, RLB_ERR_NOMEM, 0, "out of memory decoding a message");
    if (why != NULL)
        return rlb_fail(failure, RLB_ERR_MALFORMED_MESSAGE, 0, "malformed reply: %s", why);
    const msgpack_object *type = rlb_map_get(root, "type");
    if (type == NULL || type->type != MSGPACK_OBJECT_STR)
        return rlb_fail(failure, RLB_ERR_MALFORMED_MESSAGE, 0, "a message needs a str 'type'");
    return RLB_OK;
}

/* ---- JSON (the result record for callers) ---- */

static int append(msgpack_sbuffer *out, const char *text)
{
    return msgpack_sbuffer_write(out, text, strlen(text));
}

/* %.17g reads back to the same double, and a ".0" keeps a whole number a float; JSON has no
 * non-finite numbers, so those are strings. */
static int json_double(msgpack_sbuffer *out, double value)
{
    char text[40];
    if (isnan(value))
        return append(out, "\"nan\"");
    if (isinf(value))
        return append(out, value > 0 ? "\"inf\"" : "\"-inf\"");
    snprintf(text, sizeof text, "%.17g", value);
    if (strpbrk(text, ".e") == NULL)
        strcat(text, ".0");
    return append(out, text);
}

static int json_string(msgpack_sbuffer *out, const char *text, size_t size)
{
    int status = append(out, "\"");
    for (size_t i = 0; i < size; i++) {
        unsigned char c = (unsigned char)text[i];
        char escaped[8];
        if (c == '"' || c == '\\') {
            snprintf(escaped, sizeof escaped, "\\%c", c);
            status |= append(out, escaped);
        } else if (c < 0x20) {
            snprintf(escaped, sizeof escaped, "\\u%04x", c);
            status |= append(out, escaped);
        } else {
            status |= msgpack_sbuffer_write(out, text + i, 1);
        }
    }
    return status | append(out, "\"");
}

static int json_ndarray(msgpack_sbuffer *out, const rlb_array *array)
{
    char text[32];
    size_t count = rlb_array_count(array);
    int status = append(out, "[");
    for (size_t i = 0; i < count; i++) {
        if (i > 0)
            status |= append(out, ",");
        if (array->dtype == RLB_BOOL) {
            status |= append(out, rlb_array_i64(array, i) ? "true" : "false");
        } else if (array->dtype == RLB_FLOAT32 || array->dtype == RLB_FLOAT64) {
            status |= json_double(out, rlb_array_f64(array, i));
        } else if (array->dtype == RLB_UINT64) {
            uint64_t value;
            memcpy(&value, (const char *)array->data + 8 * i, 8);
            snprintf(text, sizeof text, "%llu", (unsigned long long)value);
            status |= append(out, text);
        } else {
            snprintf(text, sizeof text, "%lld", (long long)rlb_array_i64(array, i));
            status |= append(out, text);
        }
    }
    return status | append(out, "]");
}

int rlb_object_to_json(const msgpack_object *object, msgpack_sbuffer *out)
{
    char text[32];
    int status = 0;
    rlb_array array;
    const char *why;
    switch (object->type) {
    case MSGPACK_OBJECT_NIL: return append(out, "null");
    case MSGPACK_OBJECT_BOOLEAN: return append(out, object->via.boolean ? "true" : "false");
    case MSGPACK_OBJECT_POSITIVE_INTEGER:
        snprintf(text, sizeof text, "%llu", (unsigned long long)object->via.u64);
        return append(out, text);
    case MSGPACK_OBJECT_NEGATIVE_INTEGER:
        snprintf(text, sizeof text, "%lld", (long long)object->via.i64);
        return append(out, text);
    case MSGPACK_OBJECT_FLOAT32:
    case MSGPACK_OBJECT_FLOAT64: return json_double(out, object->via.f64);
    case MSGPACK_OBJECT_STR: return json_string(out, object->via.str.ptr, object->via.str.size);
    case MSGPACK_OBJECT_BIN:
        status = append(out, "\"");
        for (uint32_t i = 0; i < object->via.bin.size; i++) {
            snprintf(text, sizeof text, "%02x", (unsigned char)object->via.bin.ptr[i]);
            status |= append(out, text);
        }
        return status | append(out, "\"");
    case MSGPACK_OBJECT_EXT:
        if (object->via.ext.type == RLB_NDARRAY_EXT
            && rlb_ndarray_parse(object->via.ext.ptr, object->via.ext.size, &array, &why) == RLB_OK)
            return json_ndarray(out, &array);
        return append(out, "null");
    case MSGPACK_OBJECT_ARRAY:
        status = append(out, "[");
        for (uint32_t i = 0; i < object->via.array.size; i++) {
            if (i > 0)
                status |= append(out, ",");
            status |= rlb_object_to_json(&object->via.array.ptr[i], out);
        }
        return status | append(out, "]");
    case MSGPACK_OBJECT_MAP:
        status = append(out, "{");
        for (uint32_t i = 0; i < object->via.map.size; i++) {
            if (i > 0)
                status |= append(out, ",");
            status |= rlb_object_to_json(&object->via.map.ptr[i].key, out);
            status |= append(out, ":");
            status |= rlb_object_to_json(&object->via.map.ptr[i].val, out);
        }
        return status | append(out, "}");
    }
    return append(out, "null");
}

/* ---- requests ---- */

static int pack_str(msgpack_packer *packer, const char *text)
{
    size_t length = strlen(text);
    return msgpack_pack_str(packer, length) | msgpack_pack_str_body(packer, text, length);
}

/* The map header, type and id common to every request. */
static int pack_head(msgpack_packer *packer, const char *type, int64_t id, size_t fields)
{
    int status = msgpack_pack_map(packer, fields + 1 + (id >= 0));
    status |= pack_str(packer, "type") | pack_str(packer, type);
    if (id >= 0)
        status |= pack_str(packer, "id") | msgpack_pack_int64(packer, id);
    return status;
}

static rlb_array vector_of(rlb_dtype dtype, const void *data, size_t count)
{
    rlb_array array = {.dtype = dtype, .ndim = 1, .shape = {(uint32_t)count}, .data = (void *)data};
    return array;
}

int rlb_pack_hello(msgpack_packer *packer, int64_t id, const int64_t *protocols,
                   size_t protocol_count, const char *access, int64_t instances, const char *client)
{
    int status = pack_head(packer, "hello", id, 4);
    status |= pack_str(packer, "protocol") | msgpack_pack_array(packer, protocol_count);
    for (size_t i = 0; i < protocol_count; i++)
        status |= msgpack_pack_int64(packer, protocols[i]);
    status |= pack_str(packer, "access") | pack_str(packer, access);
    status |= pack_str(packer, "instances") | msgpack_pack_int64(packer, instances);
    return status | pack_str(packer, "client") | pack_str(packer, client);
}

int rlb_pack_bare(msgpack_packer *packer, const char *type, int64_t id)
{
    return pack_head(packer, type, id, 0);
}

int rlb_pack_evaluate(msgpack_packer *packer, int64_t id, int checkpoint)
{
    int status = pack_head(packer, "evaluate", id, checkpoint ? 1 : 0);
    return checkpoint ? status | pack_str(packer, "checkpoint") | msgpack_pack_true(packer)
                      : status;
}

int rlb_pack_start(msgpack_packer *packer, int64_t id, const uint64_t *seeds, size_t count)
{
    int status = pack_head(packer, "start", id, 1);
    if (seeds == NULL)
        return status | pack_str(packer, "count") | msgpack_pack_uint64(packer, count);
    rlb_array array = vector_of(RLB_UINT64, seeds, count);
    return status | pack_str(packer, "seeds") | rlb_pack_ndarray(packer, &array);
}

int rlb_pack_sample(msgpack_packer *packer, int64_t id, const rlb_array *states,
                    const rlb_array *actions, const uint64_t *seeds)
{
    int status = pack_head(packer, "sample", id, seeds ? 3 : 2);
    status |= pack_str(packer, "states") | rlb_pack_ndarray(packer, states);
    status |= pack_str(packer, "actions") | rlb_pack_ndarray(packer, actions);
    if (seeds != NULL) {
        rlb_array array = vector_of(RLB_UINT64, seeds, states->shape[0]);
        status |= pack_str(packer, "seeds") | rlb_pack_ndarray(packer, &array);
    }
    return status;
}

int rlb_pack_reset(msgpack_packer *packer, int64_t id, const int64_t *instances, size_t count)
{
    int status = pack_head(packer, "reset", id, instances ? 1 : 0);
    if (instances != NULL) {
        rlb_array array = vector_of(RLB_INT64, instances, count);
        status |= pack_str(packer, "instances") | rlb_pack_ndarray(packer, &array);
    }
    return status;
}

int rlb_pack_actions(msgpack_packer *packer, const char *type, int64_t id, const rlb_array *actions)
{
    return pack_head(packer, type, id, 1) | pack_str(packer, "actions")
           | rlb_pack_ndarray(packer, actions);
}
