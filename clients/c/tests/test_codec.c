/* test_codec: every vector of protocol/vectors (README.md there), decoded and encoded.
 *
 * values.json and messages.json: the bytes decode to the logical value, and the value,
 * encoded with the primitives the library uses (msgpack-c's shortest-form packers and
 * rlb_pack_ndarray), gives exactly the bytes. Request messages are also rebuilt through the
 * library's request builders, which is how the client really sends them, except one: a step
 * whose actions are a tuple of batches, which the C API never sends (decoding it is enough).
 * frames.json: written and read through the pipe framing. invalid.json: every vector refused
 * with its error, and a too-large frame refused without reading its body. */
#define _GNU_SOURCE
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <unistd.h>

#include "internal.h"
#include "json.h"

static int checks, failures;

static void check(int ok, const char *file, const char *name, const char *what)
{
    checks++;
    if (!ok) {
        failures++;
        fprintf(stderr, "FAIL %s %s: %s\n", file, name, what);
    }
}

/* ---- hex and files ---- */

static unsigned char *from_hex(const char *hex, size_t *size)
{
    size_t length = strlen(hex);
    unsigned char *bytes = malloc(length / 2 + 1);
    for (size_t i = 0; i < length / 2; i++) {
        unsigned value;
        sscanf(hex + 2 * i, "%2x", &value);
        bytes[i] = (unsigned char)value;
    }
    *size = length / 2;
    return bytes;
}

static int same_bytes(const char *hex, const void *data, size_t size)
{
    size_t expected_size;
    unsigned char *expected = from_hex(hex, &expected_size);
    int same = expected_size == size && memcmp(expected, data, size) == 0;
    free(expected);
    return same;
}

static json *load(const char *folder, const char *name)
{
    char path[4096];
    snprintf(path, sizeof path, "%s/%s", folder, name);
    FILE *file = fopen(path, "rb");
    if (file == NULL) {
        fprintf(stderr, "cannot open %s\n", path);
        exit(2);
    }
    fseek(file, 0, SEEK_END);
    long size = ftell(file);
    rewind(file);
    char *text = malloc((size_t)size);
    size_t got = fread(text, 1, (size_t)size, file);
    fclose(file);
    json *document = json_parse(text, got);
    free(text);
    if (document == NULL) {
        fprintf(stderr, "cannot parse %s\n", path);
        exit(2);
    }
    return document;
}

/* ---- logical values ---- */

static const char *const DTYPE_NAMES[] = {NULL,    "bool",   "int8",    "uint8",
                                          "int16", "uint16", "int32",   "uint32",
                                          "int64", "uint64", "float32", "float64"};

/* The wrapper's key if value is {"$ndarray"|"$bin"|"$ext"|"$float": ...}, else NULL. */
static const char *wrapper(const json *value)
{
    static const char *const WRAPPERS[] = {"$ndarray", "$bin", "$ext", "$float"};
    if (value->kind != JSON_OBJECT || value->count != 1)
        return NULL;
    for (int i = 0; i < 4; i++)
        if (strcmp(value->keys[0], WRAPPERS[i]) == 0)
            return WRAPPERS[i];
    return NULL;
}

static double special_float(const json *value)
{
    if (value->kind == JSON_FLOAT)
        return value->number;
    if (value->kind == JSON_INT)
        return value->negative ? -(double)value->magnitude : (double)value->magnitude;
    return strcmp(value->text, "nan") == 0   ? NAN
           : strcmp(value->text, "inf") == 0 ? INFINITY
                                             : -INFINITY;
}

static int64_t json_int(const json *value)
{
    return value->negative ? (int64_t)(0 - value->magnitude) : (int64_t)value->magnitude;
}

/* Builds the array a {"$ndarray": ...} wrapper describes; data is malloc'd. */
static void array_from_json(const json *value, rlb_array *out)
{
    const json *body = json_get(value, "$ndarray");
    const json *shape = json_get(body, "shape"), *data = json_get(body, "data");
    memset(out, 0, sizeof *out);
    for (int code = 1; code <= RLB_FLOAT64; code++)
        if (strcmp(json_get(body, "dtype")->text, DTYPE_NAMES[code]) == 0)
            out->dtype = (rlb_dtype)code;
    out->ndim = (uint32_t)shape->count;
    for (size_t i = 0; i < shape->count; i++)
        out->shape[i] = (uint32_t)shape->items[i].magnitude;
    size_t item_size = rlb_dtype_size(out->dtype);
    unsigned char *bytes = calloc(data->count + 1, item_size);
    for (size_t i = 0; i < data->count; i++) {
        const json *element = &data->items[i];
        if (out->dtype == RLB_FLOAT32) {
            float single = (float)special_float(element);
            memcpy(bytes + i * item_size, &single, item_size);
        } else if (out->dtype == RLB_FLOAT64) {
            double real = special_float(element);
            memcpy(bytes + i * item_size, &real, item_size);
        } else { /* little-endian: the low bytes of the int64 are the element */
            int64_t integer = element->kind == JSON_INT ? json_int(element) : element->boolean;
            memcpy(bytes + i * item_size, &integer, item_size);
        }
    }
    out->data = bytes;
}

static int same_double(double a, double b)
{
    return (isnan(a) && isnan(b)) || (a == b && signbit(a) == signbit(b));
}

static int matches(const msgpack_object *object, const json *value);

static int ndarray_matches(const msgpack_object *object, const json *value)
{
    rlb_array got, want;
    const char *why;
    if (object->type != MSGPACK_OBJECT_EXT || object->via.ext.type != RLB_NDARRAY_EXT
        || rlb_ndarray_parse(object->via.ext.ptr, object->via.ext.size, &got, &why) != RLB_OK)
        return 0;
    array_from_json(value, &want);
    int same = got.dtype == want.dtype && got.ndim == want.ndim
               && memcmp(got.shape, want.shape, 4 * got.ndim) == 0;
    size_t count = rlb_array_count(&want);
    for (size_t i = 0; same && i < count; i++) {
        if (got.dtype == RLB_FLOAT32 || got.dtype == RLB_FLOAT64)
            same = same_double(rlb_array_f64(&got, i), rlb_array_f64(&want, i));
        else
            same = rlb_array_i64(&got, i) == rlb_array_i64(&want, i);
    }
    free(want.data);
    return same;
}

static int bytes_match(const char *data, size_t size, const json *hex)
{
    return same_bytes(hex->text, data, size);
}

static int matches(const msgpack_object *object, const json *value)
{
    const char *kind = wrapper(value);
    if (kind != NULL && strcmp(kind, "$ndarray") == 0)
        return ndarray_matches(object, value);
    if (kind != NULL && strcmp(kind, "$bin") == 0)
        return object->type == MSGPACK_OBJECT_BIN
               && bytes_match(object->via.bin.ptr, object->via.bin.size, json_get(value, "$bin"));
    if (kind != NULL && strcmp(kind, "$ext") == 0) {
        const json *ext = json_get(value, "$ext");
        return object->type == MSGPACK_OBJECT_EXT
               && object->via.ext.type == json_int(json_get(ext, "code"))
               && bytes_match(object->via.ext.ptr, object->via.ext.size, json_get(ext, "hex"));
    }
    if (kind != NULL) /* $float */
        return (object->type == MSGPACK_OBJECT_FLOAT64 || object->type == MSGPACK_OBJECT_FLOAT32)
               && same_double(object->via.f64, special_float(json_get(value, "$float")));
    switch (value->kind) {
    case JSON_NULL: return object->type == MSGPACK_OBJECT_NIL;
    case JSON_BOOL:
        return object->type == MSGPACK_OBJECT_BOOLEAN && object->via.boolean == value->boolean;
    case JSON_INT:
        if (value->negative)
            return object->type == MSGPACK_OBJECT_NEGATIVE_INTEGER
                   && object->via.i64 == json_int(value);
        return object->type == MSGPACK_OBJECT_POSITIVE_INTEGER
               && object->via.u64 == value->magnitude;
    case JSON_FLOAT:
        return (object->type == MSGPACK_OBJECT_FLOAT64 || object->type == MSGPACK_OBJECT_FLOAT32)
               && same_double(object->via.f64, value->number);
    case JSON_STRING:
        return object->type == MSGPACK_OBJECT_STR && object->via.str.size == value->length
               && memcmp(object->via.str.ptr, value->text, value->length) == 0;
    case JSON_ARRAY:
        if (object->type != MSGPACK_OBJECT_ARRAY || object->via.array.size != value->count)
            return 0;
        for (size_t i = 0; i < value->count; i++)
            if (!matches(&object->via.array.ptr[i], &value->items[i]))
                return 0;
        return 1;
    case JSON_OBJECT:
        if (object->type != MSGPACK_OBJECT_MAP || object->via.map.size != value->count)
            return 0;
        for (size_t i = 0; i < value->count; i++) /* same keys in the same order */
            if (!rlb_is_str(&object->via.map.ptr[i].key, value->keys[i])
                || !matches(&object->via.map.ptr[i].val, &value->items[i]))
                return 0;
        return 1;
    }
    return 0;
}

/* ---- encoding a logical value ---- */

static void pack_bytes(msgpack_packer *packer, const json *hex, int ext_code, int is_ext)
{
    size_t size;
    unsigned char *bytes = from_hex(hex->text, &size);
    if (is_ext) {
        msgpack_pack_ext(packer, size, (int8_t)ext_code);
        msgpack_pack_ext_body(packer, bytes, size);
    } else {
        msgpack_pack_bin(packer, size);
        msgpack_pack_bin_body(packer, bytes, size);
    }
    free(bytes);
}

static void pack_value(msgpack_packer *packer, const json *value)
{
    const char *kind = wrapper(value);
    if (kind != NULL && strcmp(kind, "$ndarray") == 0) {
        rlb_array array;
        array_from_json(value, &array);
        rlb_pack_ndarray(packer, &array);
        free(array.data);
        return;
    }
    if (kind != NULL && strcmp(kind, "$bin") == 0) {
        pack_bytes(packer, json_get(value, "$bin"), 0, 0);
        return;
    }
    if (kind != NULL && strcmp(kind, "$ext") == 0) {
        const json *ext = json_get(value, "$ext");
        pack_bytes(packer, json_get(ext, "hex"), (int)json_int(json_get(ext, "code")), 1);
        return;
    }
    if (kind != NULL) {
        msgpack_pack_double(packer, special_float(json_get(value, "$float")));
        return;
    }
    switch (value->kind) {
    case JSON_NULL: msgpack_pack_nil(packer); return;
    case JSON_BOOL: value->boolean ? msgpack_pack_true(packer) : msgpack_pack_false(packer); return;
    case JSON_INT:
        if (value->negative)
            msgpack_pack_int64(packer, json_int(value));
        else
            msgpack_pack_uint64(packer, value->magnitude);
        return;
    case JSON_FLOAT: msgpack_pack_double(packer, value->number); return;
    case JSON_STRING:
        msgpack_pack_str(packer, value->length);
        msgpack_pack_str_body(packer, value->text, value->length);
        return;
    case JSON_ARRAY:
        msgpack_pack_array(packer, value->count);
        for (size_t i = 0; i < value->count; i++)
            pack_value(packer, &value->items[i]);
        return;
    case JSON_OBJECT:
        msgpack_pack_map(packer, value->count);
        for (size_t i = 0; i < value->count; i++) {
            size_t length = strlen(value->keys[i]);
            msgpack_pack_str(packer, length);
            msgpack_pack_str_body(packer, value->keys[i], length);
            pack_value(packer, &value->items[i]);
        }
        return;
    }
}

static int encodes_to(const json *value, const char *hex)
{
    msgpack_sbuffer buffer;
    msgpack_packer packer;
    msgpack_sbuffer_init(&buffer);
    msgpack_packer_init(&packer, &buffer, msgpack_sbuffer_write);
    pack_value(&packer, value);
    int same = same_bytes(hex, buffer.data, buffer.size);
    msgpack_sbuffer_destroy(&buffer);
    return same;
}

/* Decodes a bare value: exactly one msgpack value, nothing after it. */
static int decodes_to(const char *hex, const json *value)
{
    size_t size, offset = 0;
    unsigned char *bytes = from_hex(hex, &size);
    msgpack_unpacked unpacked;
    msgpack_unpacked_init(&unpacked);
    int ok =
        msgpack_unpack_next(&unpacked, (const char *)bytes, size, &offset) == MSGPACK_UNPACK_SUCCESS
        && offset == size && matches(&unpacked.data, value);
    msgpack_unpacked_destroy(&unpacked);
    free(bytes);
    return ok;
}

/* ---- the four files ---- */

static void values_file(const json *vectors)
{
    for (size_t i = 0; i < vectors->count; i++) {
        const json *vector = &vectors->items[i];
        const char *name = json_get(vector, "name")->text, *hex = json_get(vector, "hex")->text;
        const json *value = json_get(vector, "value"),
                   *alternatives = json_get(vector, "also_decodes_from");
        check(decodes_to(hex, value), "values", name, "decode");
        check(encodes_to(value, hex), "values", name, "encode");
        for (size_t k = 0; alternatives && k < alternatives->count; k++)
            check(decodes_to(alternatives->items[k].text, value), "values", name,
                  "also_decodes_from");
    }
}

/* A request rebuilt with the library's builders; 0 if the C API never sends this form. */
static int build_request(const json *message, msgpack_packer *packer)
{
    const char *type = json_get(message, "type")->text;
    const json *id_field = json_get(message, "id");
    int64_t id = id_field ? json_int(id_field) : -1;
    rlb_array a, b;
    int built = 1;
    if (strcmp(type, "hello") == 0) {
        const json *list = json_get(message, "protocol");
        int64_t protocols[8];
        for (size_t i = 0; i < list->count && i < 8; i++)
            protocols[i] = json_int(&list->items[i]);
        rlb_pack_hello(packer, id, protocols, list->count, json_get(message, "access")->text,
                       json_int(json_get(message, "instances")), json_get(message, "client")->text);
    } else if (strcmp(type, "start") == 0 && json_get(message, "seeds")) {
        array_from_json(json_get(message, "seeds"), &a);
        rlb_pack_start(packer, id, a.data, a.shape[0]);
        free(a.data);
    } else if (strcmp(type, "start") == 0) {
        rlb_pack_start(packer, id, NULL, (size_t)json_int(json_get(message, "count")));
    } else if (strcmp(type, "sample") == 0) {
        rlb_array seeds = {0};
        array_from_json(json_get(message, "states"), &a);
        array_from_json(json_get(message, "actions"), &b);
        if (json_get(message, "seeds"))
            array_from_json(json_get(message, "seeds"), &seeds);
        rlb_pack_sample(packer, id, &a, &b, seeds.data);
        free(a.data);
        free(b.data);
        free(seeds.data);
    } else if (strcmp(type, "reset") == 0 && json_get(message, "instances")) {
        array_from_json(json_get(message, "instances"), &a);
        rlb_pack_reset(packer, id, a.data, a.shape[0]);
        free(a.data);
    } else if (strcmp(type, "step") == 0 || strcmp(type, "act") == 0) {
        const json *actions = json_get(message, "actions");
        built = wrapper(actions) != NULL; /* a tuple of batches: not a form the C API sends */
        if (built) {
            array_from_json(actions, &a);
            rlb_pack_actions(packer, type, id, &a);
            free(a.data);
        }
    } else if (strcmp(type, "reset") == 0) {
        rlb_pack_reset(packer, id, NULL, 0);
    } else {
        rlb_pack_bare(packer, type, id);
    }
    return built;
}

static void messages_file(const json *vectors)
{
    for (size_t i = 0; i < vectors->count; i++) {
        const json *vector = &vectors->items[i];
        const char *name = json_get(vector, "name")->text, *hex = json_get(vector, "hex")->text;
        const json *message = json_get(vector, "message");
        size_t size;
        unsigned char *bytes = from_hex(hex, &size);
        msgpack_unpacked unpacked;
        rlb_failure failure;
        msgpack_unpacked_init(&unpacked);
        check(rlb_decode_message((const char *)bytes, size, &unpacked, &failure) == RLB_OK
                  && matches(&unpacked.data, message),
              "messages", name, "decode as a message");
        msgpack_unpacked_destroy(&unpacked);
        free(bytes);
        check(encodes_to(message, hex), "messages", name, "encode");
        if (strcmp(json_get(vector, "direction")->text, "request") == 0) {
            msgpack_sbuffer buffer;
            msgpack_packer packer;
            msgpack_sbuffer_init(&buffer);
            msgpack_packer_init(&packer, &buffer, msgpack_sbuffer_write);
            if (build_request(message, &packer))
                check(same_bytes(hex, buffer.data, buffer.size), "messages", name,
                      "request builder");
            msgpack_sbuffer_destroy(&buffer);
        }
    }
}

/* Feeds bytes into a pipe and closes its write end: a byte stream that ends. */
static int stream_of(const unsigned char *bytes, size_t size)
{
    int ends[2];
    if (pipe(ends) != 0 || write(ends[1], bytes, size) != (ssize_t)size) {
        perror("pipe");
        exit(2);
    }
    close(ends[1]);
    return ends[0];
}

static void frames_file(const json *vectors)
{
    for (size_t i = 0; i < vectors->count; i++) {
        const json *vector = &vectors->items[i];
        const char *name = json_get(vector, "name")->text, *hex = json_get(vector, "hex")->text;
        const json *message = json_get(vector, "message");
        size_t size, body_size;
        rlb_failure failure;
        unsigned char *bytes = from_hex(hex, &size);
        /* Reading: one body, then a clean end. */
        int fd = stream_of(bytes, size);
        char *body = NULL;
        check(rlb_frame_read(fd, RLB_MAX_FRAME, 0, &body, &body_size, &failure) == RLB_OK
                  && body_size == size - 4 && memcmp(body, bytes + 4, body_size) == 0,
              "frames", name, "read the body");
        char *more = NULL;
        check(rlb_frame_read(fd, RLB_MAX_FRAME, 0, &more, &body_size, &failure) == RLB_ERR_CLOSED,
              "frames", name, "clean end after the frame");
        close(fd);
        if (message->kind == JSON_NULL) { /* frame_empty_body: framing fine, body not */
            msgpack_unpacked unpacked;
            msgpack_unpacked_init(&unpacked);
            check(rlb_decode_message(body, size - 4, &unpacked, &failure)
                      == RLB_ERR_MALFORMED_MESSAGE,
                  "frames", name, "body_error");
            msgpack_unpacked_destroy(&unpacked);
        } else { /* Writing: the message through the framing gives exactly the bytes. */
            msgpack_sbuffer buffer;
            msgpack_packer packer;
            int ends[2];
            unsigned char written[65536];
            msgpack_sbuffer_init(&buffer);
            msgpack_packer_init(&packer, &buffer, msgpack_sbuffer_write);
            pack_value(&packer, message);
            check(pipe(ends) == 0
                      && rlb_frame_write(ends[1], buffer.data, buffer.size, &failure) == RLB_OK,
                  "frames", name, "write");
            close(ends[1]);
            ssize_t got = read(ends[0], written, sizeof written);
            close(ends[0]);
            check(got >= 0 && same_bytes(hex, written, (size_t)got), "frames", name,
                  "written bytes");
            msgpack_sbuffer_destroy(&buffer);
        }
        free(body);
        free(bytes);
    }
}

static void invalid_file(const json *vectors)
{
    for (size_t i = 0; i < vectors->count; i++) {
        const json *vector = &vectors->items[i];
        const char *name = json_get(vector, "name")->text, *hex = json_get(vector, "hex")->text;
        const char *error = json_get(vector, "error")->text;
        size_t size;
        rlb_failure failure;
        unsigned char *bytes = from_hex(hex, &size);
        if (strcmp(json_get(vector, "input")->text, "body") == 0) {
            msgpack_unpacked unpacked;
            msgpack_unpacked_init(&unpacked);
            check(strcmp(error, "malformed_message") == 0
                      && rlb_decode_message((const char *)bytes, size, &unpacked, &failure)
                             == RLB_ERR_MALFORMED_MESSAGE,
                  "invalid", name, "refused as malformed_message");
            msgpack_unpacked_destroy(&unpacked);
            free(bytes);
            continue;
        }
        const json *frames = json_get(vector, "frames");
        int fd = stream_of(bytes, size);
        size_t consumed = 0;
        for (size_t k = 0; k < frames->count; k++) {
            char *body = NULL;
            size_t body_size;
            check(rlb_frame_read(fd, RLB_MAX_FRAME, 0, &body, &body_size, &failure) == RLB_OK
                      && same_bytes(frames->items[k].text, body, body_size),
                  "invalid", name, "a frame before the error");
            consumed += 4 + body_size;
            free(body);
        }
        char *body = NULL;
        size_t body_size;
        rlb_error expected =
            strcmp(error, "truncated") == 0 ? RLB_ERR_TRUNCATED : RLB_ERR_FRAME_TOO_LARGE;
        check(rlb_frame_read(fd, RLB_MAX_FRAME, 0, &body, &body_size, &failure) == expected
                  && failure.fatal,
              "invalid", name, error);
        if (expected == RLB_ERR_FRAME_TOO_LARGE) { /* the body was left unread */
            char rest[64];
            ssize_t left = read(fd, rest, sizeof rest);
            check(left == (ssize_t)(size - consumed - 4), "invalid", name, "body not read");
        }
        close(fd);
        free(bytes);
    }
}

int main(int argc, char **argv)
{
    static const char *const FILES[] = {"values.json", "messages.json", "frames.json",
                                        "invalid.json"};
    static void (*const RUN[])(const json *) = {values_file, messages_file, frames_file,
                                                invalid_file};
    if (argc != 2) {
        fprintf(stderr, "usage: %s PROTOCOL_VECTORS_FOLDER\n", argv[0]);
        return 2;
    }
    for (int f = 0; f < 4; f++) {
        json *document = load(argv[1], FILES[f]);
        const json *vectors = json_get(document, "vectors");
        int before = checks;
        RUN[f](vectors);
        printf("test_codec: %s: %zu vectors, %d checks\n", FILES[f], vectors->count,
               checks - before);
        json_free(document);
    }
    printf("test_codec: %d checks, %d failures\n", checks, failures);
    return failures ? 1 : 0;
}
