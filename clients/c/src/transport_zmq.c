/* transport_zmq.c: one DEALER socket is one session, one frame one message (SPEC.md 2.3). */
#include <errno.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>
#include <zmq.h>

#include "internal.h"

/* A disconnect loses the session on the server (SPEC.md 2.3), so it is watched too. */
#define WATCHED_EVENTS                                                                             \
    (ZMQ_EVENT_HANDSHAKE_FAILED_AUTH | ZMQ_EVENT_HANDSHAKE_FAILED_PROTOCOL                         \
     | ZMQ_EVENT_HANDSHAKE_FAILED_NO_DETAIL | ZMQ_EVENT_DISCONNECTED)
#define Z85_KEY_LENGTH 40

typedef struct zmq_transport {
    rlb_transport base;
    void *context, *socket, *monitor;
    int timeout_ms;
} zmq_transport;

/* Why a handshake failed, in words a user can act on. */
static const char *refusal(uint16_t event)
{
    if (event == ZMQ_EVENT_HANDSHAKE_FAILED_AUTH)
        return "the server refused this client's CURVE key (not among its authorized keys)";
    if (event == ZMQ_EVENT_HANDSHAKE_FAILED_PROTOCOL)
        return "the handshake failed: client and server disagree on security (a tcp server "
               "needs CURVE keys: set RLBENCH_SERVER_KEY and RLBENCH_CLIENT_KEY)";
    return "the handshake failed: is RLBENCH_SERVER_KEY the public key of this server?";
}

static rlb_error zmq_failure(rlb_failure *failure, rlb_error code, const char *what)
{
    return rlb_fail(failure, code, 1, "%s: %s", what, zmq_strerror(zmq_errno()));
}

static rlb_error zmq_transport_send(rlb_transport *self, const char *body, size_t size,
                                    rlb_failure *failure)
{
    zmq_transport *transport = (zmq_transport *)self;
    while (zmq_send(transport->socket, body, size, 0) < 0) {
        if (zmq_errno() != EINTR)
            return zmq_failure(failure, RLB_ERR_CLOSED, "sending a request");
    }
    return RLB_OK;
}

/* A failed handshake is unauthorized; a dropped connection took the session with it. */
static rlb_error monitor_event(zmq_transport *transport, rlb_failure *failure)
{
    zmq_msg_t event;
    zmq_msg_init(&event);
    uint16_t number = ZMQ_EVENT_HANDSHAKE_FAILED_NO_DETAIL;
    if (zmq_msg_recv(&event, transport->monitor, 0) >= 2)
        memcpy(&number, zmq_msg_data(&event), sizeof number);
    while (zmq_msg_more(&event) && zmq_msg_recv(&event, transport->monitor, 0) >= 0)
        continue; /* the event's second frame: the endpoint */
    zmq_msg_close(&event);
    if (number == ZMQ_EVENT_DISCONNECTED)
        return rlb_fail(failure, RLB_ERR_CLOSED, 1, "the server dropped the connection");
    return rlb_fail(failure, RLB_ERR_UNAUTHORIZED, 1, "%s", refusal(number));
}

/* A reply of several frames is not a message: read them all, then refuse it. */
static rlb_error take_reply(zmq_transport *transport, char **body, size_t *size,
                            rlb_failure *failure)
{
    zmq_msg_t message;
    zmq_msg_init(&message);
    if (zmq_msg_recv(&message, transport->socket, 0) < 0) {
        zmq_msg_close(&message);
        return zmq_failure(failure, RLB_ERR_CLOSED, "receiving a reply");
    }
    int frames = 1;
    while (zmq_msg_more(&message)) {
        if (zmq_msg_recv(&message, transport->socket, 0) < 0)
            break;
        frames++;
    }
    rlb_error status = RLB_OK;
    if (frames > 1) {
        status = rlb_fail(failure, RLB_ERR_MALFORMED_MESSAGE, 0,
                          "a reply of %d ZeroMQ frames (one message is one frame)", frames);
    } else {
        *size = zmq_msg_size(&message);
        *body = malloc(*size + 1);
        if (*body == NULL)
            status = rlb_fail(failure, RLB_ERR_NOMEM, 1, "out of memory for a reply");
        else if (*size > 0)
            memcpy(*body, zmq_msg_data(&message), *size);
    }
    zmq_msg_close(&message);
    return status;
}

/* Waits for the reply, the deadline, a failed handshake or a disconnect, whichever is first. */
static rlb_error zmq_transport_recv(rlb_transport *self, char **body, size_t *size,
                                    rlb_failure *failure)
{
    zmq_transport *transport = (zmq_transport *)self;
    int64_t deadline = transport->timeout_ms > 0 ? rlb_now_ms() + transport->timeout_ms : -1;
    for (;;) {
        zmq_pollitem_t items[2] = {{transport->socket, 0, ZMQ_POLLIN, 0},
                                   {transport->monitor, 0, ZMQ_POLLIN, 0}};
        long wait = -1;
        if (deadline >= 0) {
            int64_t left = deadline - rlb_now_ms();
            wait = left > 0 ? (long)left : 0;
        }
        int ready = zmq_poll(items, 2, wait);
        if (ready < 0) {
            if (zmq_errno() == EINTR)
                continue;
            return zmq_failure(failure, RLB_ERR_SYSTEM, "zmq_poll");
        }
        if (items[0].revents & ZMQ_POLLIN)
            return take_reply(transport, body, size, failure);
        if (items[1].revents & ZMQ_POLLIN)
            return monitor_event(transport, failure);
        if (ready == 0 && deadline >= 0)
            return rlb_fail(failure, RLB_ERR_TIMEOUT, 1, "no reply within %d ms",
                            transport->timeout_ms);
    }
}

static void zmq_transport_destroy(rlb_transport *self)
{
    zmq_transport *transport = (zmq_transport *)self;
    if (transport->socket != NULL) {
        zmq_socket_monitor(transport->socket, NULL, 0);
        zmq_close(transport->socket);
    }
    if (transport->monitor != NULL)
        zmq_close(transport->monitor);
    if (transport->context != NULL)
        zmq_ctx_term(transport->context);
    free(transport);
}

static rlb_error set_curve_keys(void *socket, const char *server_key, const char *client_key,
                                rlb_failure *failure)
{
    char public_key[Z85_KEY_LENGTH + 1];
    if (strlen(server_key) != Z85_KEY_LENGTH || strlen(client_key) != Z85_KEY_LENGTH
        || zmq_curve_public(public_key, client_key) != 0
        || zmq_setsockopt(socket, ZMQ_CURVE_SERVERKEY, server_key, Z85_KEY_LENGTH) != 0
        || zmq_setsockopt(socket, ZMQ_CURVE_PUBLICKEY, public_key, Z85_KEY_LENGTH) != 0
        || zmq_setsockopt(socket, ZMQ_CURVE_SECRETKEY, client_key, Z85_KEY_LENGTH) != 0)
        return rlb_fail(
            failure, RLB_ERR_USAGE, 1,
            "a CURVE key must be 40 characters of Z85 text (rlbench keygen prints them)");
    return RLB_OK;
}

rlb_error rlb_zmq_transport(const char *address, const char *server_key, const char *client_key,
                            int timeout_ms, rlb_transport **out, rlb_failure *failure)
{
    if ((server_key == NULL) != (client_key == NULL))
        return rlb_fail(failure, RLB_ERR_USAGE, 1,
                        "CURVE needs both keys: RLBENCH_SERVER_KEY and RLBENCH_CLIENT_KEY");
    zmq_transport *transport = calloc(1, sizeof *transport);
    if (transport == NULL)
        return rlb_fail(failure, RLB_ERR_NOMEM, 1, "out of memory");
    transport->base.send = zmq_transport_send;
    transport->base.recv = zmq_transport_recv;
    transport->base.destroy = zmq_transport_destroy;
    transport->timeout_ms = timeout_ms;
    rlb_error status = RLB_OK;
    int linger = 0;
    int64_t max_message = RLB_MAX_FRAME;
    char monitor_address[64];
    snprintf(monitor_address, sizeof monitor_address, "inproc://rlbench-monitor-%p",
             (void *)transport);
    transport->context = zmq_ctx_new();
    if (transport->context == NULL
        || (transport->socket = zmq_socket(transport->context, ZMQ_DEALER)) == NULL
        || zmq_setsockopt(transport->socket, ZMQ_LINGER, &linger, sizeof linger) != 0
        || zmq_setsockopt(transport->socket, ZMQ_MAXMSGSIZE, &max_message, sizeof max_message) != 0)
        status = zmq_failure(failure, RLB_ERR_SYSTEM, "creating a ZeroMQ socket");
    if (status == RLB_OK && server_key != NULL)
        status = set_curve_keys(transport->socket, server_key, client_key, failure);
    /* The monitor is connected before the socket, so no handshake event can be missed. */
    if (status == RLB_OK
        && (zmq_socket_monitor(transport->socket, monitor_address, WATCHED_EVENTS) != 0
            || (transport->monitor = zmq_socket(transport->context, ZMQ_PAIR)) == NULL
            || zmq_setsockopt(transport->monitor, ZMQ_LINGER, &linger, sizeof linger) != 0
            || zmq_connect(transport->monitor, monitor_address) != 0))
        status = zmq_failure(failure, RLB_ERR_SYSTEM, "starting the socket monitor");
    if (status == RLB_OK && zmq_connect(transport->socket, address) != 0)
        status = rlb_fail(failure, RLB_ERR_UNSUPPORTED, 1, "cannot connect to %s: %s", address,
                          zmq_strerror(zmq_errno()));
    if (status != RLB_OK) {
        zmq_transport_destroy(&transport->base);
        return status;
    }
    *out = &transport->base;
    return RLB_OK;
}
