/* test_zmq: the ZeroMQ transport against a scripted ROUTER server in a thread.
 *
 * ipc: a session, a reply of two frames (malformed, not fatal), a silent server (the
 * deadline), a server that drops the connection (closed, without a deadline). tcp with CURVE and a
 * ZAP handler that admits one client key: keys from options and from the environment work; a
 * refused key, no keys and a wrong server key are each reported as unauthorized at once (well
 * before the deadline); unusable key text is usage. */
#define _GNU_SOURCE
#include <pthread.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>
#include <unistd.h>
#include <zmq.h>

#include "internal.h"
#include "check.h"

#define MAX_SCRIPT 8

static json *messages;

/* What the server thread answers, request by request; an empty script means silence. */
static struct {
    pthread_mutex_t lock;
    const char *replies[MAX_SCRIPT];
    int frames[MAX_SCRIPT];
    int count;
    int stop;
} script = {.lock = PTHREAD_MUTEX_INITIALIZER};

static char server_public[41], server_secret[41], client_public[41], client_secret[41];
static char other_public[41], other_secret[41];
static char ipc_address[256], tcp_address[256];
static void *context;

/* Queues a reply: the vector `name` in `frames` copies, one ZeroMQ frame each; or, with
 * NULL, the server drops the connection instead of answering. */
static void expect(const char *name, int frames)
{
    pthread_mutex_lock(&script.lock);
    script.replies[script.count] = name ? vector_hex(messages, name) : NULL;
    script.frames[script.count++] = frames;
    pthread_mutex_unlock(&script.lock);
}

static void send_hex(void *socket, const char *hex, int more)
{
    size_t size;
    unsigned char *body = hex_bytes(hex, &size);
    zmq_send(socket, body, size, more ? ZMQ_SNDMORE : 0);
    free(body);
}

/* One request on a ROUTER: answer it from the script, or stay silent. Returns 0 when the
 * script says to drop the connection. */
static int answer(void *router)
{
    int keep = 1;
    char identity[256];
    int size = zmq_recv(router, identity, sizeof identity, 0);
    zmq_msg_t part;
    zmq_msg_init(&part);
    while (zmq_msg_recv(&part, router, 0) >= 0 && zmq_msg_more(&part))
        continue;
    zmq_msg_close(&part);
    pthread_mutex_lock(&script.lock);
    if (script.count > 0 && size > 0) {
        keep = script.replies[0] != NULL;
        if (keep)
            zmq_send(router, identity, (size_t)size, ZMQ_SNDMORE);
        for (int frame = 0; frame < script.frames[0]; frame++)
            send_hex(router, script.replies[0], frame + 1 < script.frames[0]);
        script.count--;
        memmove(script.replies, script.replies + 1,
                sizeof script.replies[0] * (size_t)script.count);
        memmove(script.frames, script.frames + 1, sizeof script.frames[0] * (size_t)script.count);
    }
    pthread_mutex_unlock(&script.lock);
    return keep;
}

static void *bound_router(const char *address)
{
    int linger = 0;
    void *router = zmq_socket(context, ZMQ_ROUTER);
    zmq_setsockopt(router, ZMQ_LINGER, &linger, sizeof linger);
    zmq_bind(router, address);
    return router;
}

/* ZAP (RFC 27): admit the one client key, refuse every other. */
static void authenticate(void *handler)
{
    zmq_msg_t frames[7];
    int count = 0;
    for (int more = 1; more && count < 7; count++) {
        zmq_msg_init(&frames[count]);
        zmq_msg_recv(&frames[count], handler, 0);
        more = zmq_msg_more(&frames[count]);
    }
    uint8_t admitted[32];
    zmq_z85_decode(admitted, client_public);
    int ok = count == 7 && zmq_msg_size(&frames[6]) == 32
             && memcmp(zmq_msg_data(&frames[6]), admitted, 32) == 0;
    zmq_send(handler, "1.0", 3, ZMQ_SNDMORE);
    zmq_send(handler, zmq_msg_data(&frames[1]), zmq_msg_size(&frames[1]), ZMQ_SNDMORE);
    zmq_send(handler, ok ? "200" : "400", 3, ZMQ_SNDMORE);
    zmq_send(handler, ok ? "OK" : "unknown key", ok ? 2 : 11, ZMQ_SNDMORE);
    zmq_send(handler, "", 0, ZMQ_SNDMORE);
    zmq_send(handler, "", 0, 0);
    for (int i = 0; i < count; i++)
        zmq_msg_close(&frames[i]);
}

static void *serve(void *unused)
{
    (void)unused;
    int on = 1, linger = 0;
    void *handler = zmq_socket(context, ZMQ_REP);
    zmq_bind(handler, "inproc://zeromq.zap.01");
    zmq_setsockopt(handler, ZMQ_LINGER, &linger, sizeof linger);
    void *ipc = bound_router(ipc_address);
    void *tcp = zmq_socket(context, ZMQ_ROUTER);
    zmq_setsockopt(tcp, ZMQ_LINGER, &linger, sizeof linger);
    zmq_setsockopt(tcp, ZMQ_CURVE_SERVER, &on, sizeof on);
    zmq_setsockopt(tcp, ZMQ_CURVE_SECRETKEY, server_secret, 40);
    zmq_bind(tcp, "tcp://127.0.0.1:*");
    size_t size = sizeof tcp_address;
    zmq_getsockopt(tcp, ZMQ_LAST_ENDPOINT, tcp_address, &size);
    pthread_mutex_lock(&script.lock);
    script.stop = 0; /* ready */
    pthread_mutex_unlock(&script.lock);
    for (int round = 0; round < 3000; round++) { /* at most 3000 * 20 ms */
        zmq_pollitem_t items[] = {
            {handler, 0, ZMQ_POLLIN, 0}, {ipc, 0, ZMQ_POLLIN, 0}, {tcp, 0, ZMQ_POLLIN, 0}};
        zmq_poll(items, 3, 20);
        if (items[0].revents & ZMQ_POLLIN)
            authenticate(handler);
        if ((items[1].revents & ZMQ_POLLIN) && !answer(ipc)) { /* a server restart */
            zmq_close(ipc);
            ipc = bound_router(ipc_address);
        }
        if (items[2].revents & ZMQ_POLLIN)
            answer(tcp);
        pthread_mutex_lock(&script.lock);
        int stop = script.stop == 2;
        pthread_mutex_unlock(&script.lock);
        if (stop)
            break;
    }
    zmq_close(handler);
    zmq_close(ipc);
    zmq_close(tcp);
    return NULL;
}

static double now_s(void)
{
    struct timespec now;
    clock_gettime(CLOCK_MONOTONIC, &now);
    return now.tv_sec + now.tv_nsec / 1e9;
}

static void ipc_sessions(void)
{
    rlb_session *session;
    rlb_options options = {.timeout_ms = 2000}; /* generous: valgrind on a loaded machine is slow */
    expect("welcome_discrete", 1);
    CHECK(rlb_connect(&session, ipc_address, "explicit", &options) == RLB_OK);
    expect("pong", 1);
    CHECK(rlb_ping(session) == RLB_OK);
    expect("pong", 2);
    CHECK(rlb_ping(session) == RLB_ERR_MALFORMED_MESSAGE && !rlb_is_closed(session));
    expect("pong", 1);
    CHECK(rlb_ping(session) == RLB_OK);
    CHECK(rlb_ping(session) == RLB_ERR_TIMEOUT && rlb_is_closed(session)); /* silence */
    CHECK(rlb_close(session) == RLB_OK);

    options.timeout_ms = 0; /* no deadline: only the disconnect can end the wait */
    expect("welcome_discrete", 1);
    CHECK(rlb_connect(&session, ipc_address, "explicit", &options) == RLB_OK);
    expect(NULL, 0);
    CHECK(rlb_ping(session) == RLB_ERR_CLOSED && rlb_is_closed(session));
    CHECK(rlb_close(session) == RLB_OK);
}

/* Opens a tcp session; returns the outcome and how long it took. */
static rlb_error tcp_session(const char *server_key, const char *client_key, double *seconds)
{
    rlb_session *session;
    rlb_options options = {.timeout_ms = 5000, .server_key = server_key, .client_key = client_key};
    double start = now_s();
    rlb_error status = rlb_connect(&session, tcp_address, "explicit", &options);
    *seconds = now_s() - start;
    if (status == RLB_OK) {
        expect("close_reply", 1);
        status = rlb_close(session);
    } else {
        rlb_close(session);
    }
    return status;
}

static void tcp_sessions(void)
{
    double seconds;
    expect("welcome_discrete", 1);
    CHECK(tcp_session(server_public, client_secret, &seconds) == RLB_OK);

    setenv("RLBENCH_SERVER_KEY", server_public, 1);
    setenv("RLBENCH_CLIENT_KEY", client_secret, 1);
    expect("welcome_discrete", 1);
    CHECK(tcp_session(NULL, NULL, &seconds) == RLB_OK);
    unsetenv("RLBENCH_SERVER_KEY");
    unsetenv("RLBENCH_CLIENT_KEY");

    CHECK(tcp_session(server_public, other_secret, &seconds) == RLB_ERR_UNAUTHORIZED
          && seconds < 2);
    CHECK(tcp_session(NULL, NULL, &seconds) == RLB_ERR_UNAUTHORIZED && seconds < 2);
    CHECK(tcp_session(other_public, client_secret, &seconds) == RLB_ERR_UNAUTHORIZED
          && seconds < 2);
    CHECK(tcp_session("too short", client_secret, &seconds) == RLB_ERR_USAGE);
    CHECK(tcp_session(server_public, NULL, &seconds) == RLB_ERR_USAGE);
}

int main(void)
{
    FILE *file = fopen(VECTORS "/messages.json", "rb");
    static char text[1 << 20];
    size_t size = file ? fread(text, 1, sizeof text, file) : 0;
    if (file)
        fclose(file);
    messages = json_parse(text, size);
    if (messages == NULL)
        return 2;
    zmq_curve_keypair(server_public, server_secret);
    zmq_curve_keypair(client_public, client_secret);
    zmq_curve_keypair(other_public, other_secret);
    snprintf(ipc_address, sizeof ipc_address, "ipc:///tmp/rlbench-test-zmq-%d.sock", (int)getpid());
    context = zmq_ctx_new();
    script.stop = 1;
    pthread_t server;
    pthread_create(&server, NULL, serve, NULL);
    for (int tries = 0; tries < 500; tries++) { /* until the sockets are bound */
        pthread_mutex_lock(&script.lock);
        int ready = script.stop == 0;
        pthread_mutex_unlock(&script.lock);
        if (ready)
            break;
        usleep(10000);
    }
    ipc_sessions();
    tcp_sessions();
    pthread_mutex_lock(&script.lock);
    script.stop = 2;
    pthread_mutex_unlock(&script.lock);
    pthread_join(server, NULL);
    zmq_ctx_term(context);
    unlink(ipc_address + strlen("ipc://"));
    json_free(messages);
    printf("test_zmq: %d checks, %d failures\n", checks, failures);
    return failures ? 1 : 0;
}
