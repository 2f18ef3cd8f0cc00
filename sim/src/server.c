/* server.c — tat-server: TAT sessions over TCP (docs/protocol.md).
 *
 *   tat-server --port P [--host 127.0.0.1] [--dt 1.0] [--seed S] [--max-time 1000] [--once]
 *
 * One single-threaded poll() loop serves any number of connections; each owns a
 * tat_session and a PRNG stream: a copy of the base stream, which is then jumped,
 * so with --seed the n-th connection's stream is reproducible. Input bytes may be
 * pipelined; replies are queued per connection and written when the socket is
 * writable. This file is the only place that logs or decides to exit. */
#include <arpa/inet.h>
#include <ctype.h>
#include <errno.h>
#include <fcntl.h>
#include <math.h>
#include <netinet/in.h>
#include <netinet/tcp.h>
#include <poll.h>
#include <signal.h>
#include <stdbool.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/socket.h>
#include <unistd.h>

#include "encode.h"
#include "session.h"

enum {
    READ_CHUNK = 512,           /* input bytes handled per read */
    OUT_HIGH_WATER = 64 * 1024, /* stop reading a client whose replies pile up */
};

/* The one piece of global state: the write end of the self-pipe that turns
 * SIGTERM/SIGINT into a readable fd for poll(). Only main and the handler touch it. */
static int signal_pipe_wr = -1;

/* === Options =============================================================== */

typedef struct {
    const char *host; /* numeric IPv4 or IPv6 address */
    long port;        /* 0: any free port */
    double dt;        /* --dt */
    double max_time;  /* --max-time */
    bool has_seed;    /* --seed given */
    uint64_t seed;
    bool once;        /* exit when the first client disconnects */
} options;

/* Print the usage line to f. */
static void usage(FILE *f) {
    fprintf(f, "usage: tat-server --port P [--host 127.0.0.1] [--dt 1.0] [--seed S]"
               " [--max-time 1000] [--once]\n");
}

/* Parse a whole-string double; false on garbage. */
static bool parse_double(const char *s, double *out) {
    char *end = NULL;
    errno = 0;
    *out = strtod(s, &end);
    return errno == 0 && end != s && *end == '\0' && isfinite(*out);
}

/* Parse a whole-string unsigned 64-bit number: decimal, or hex after 0x. */
static bool parse_u64(const char *s, uint64_t *out) {
    int base = (s[0] == '0' && (s[1] == 'x' || s[1] == 'X')) ? 16 : 10;
    const char *digits = base == 16 ? s + 2 : s;
    if (!isxdigit((unsigned char)digits[0])) return false; /* no sign, space or empty */
    char *end = NULL;
    errno = 0;
    unsigned long long v = strtoull(s, &end, base);
    *out = (uint64_t)v;
    return errno == 0 && *end == '\0';
}

/* Fill ss with the numeric IPv4 or IPv6 address host:port (no name lookups);
 * returns its length, 0 when host is not such an address. */
static socklen_t parse_addr(const char *host, long port, struct sockaddr_storage *ss) {
    struct sockaddr_in *v4 = (struct sockaddr_in *)ss;
    struct sockaddr_in6 *v6 = (struct sockaddr_in6 *)ss;
    memset(ss, 0, sizeof *ss);
    if (inet_pton(AF_INET, host, &v4->sin_addr) == 1) {
        v4->sin_family = AF_INET;
        v4->sin_port = htons((uint16_t)port);
        return sizeof *v4;
    }
    if (inet_pton(AF_INET6, host, &v6->sin6_addr) == 1) {
        v6->sin6_family = AF_INET6;
        v6->sin6_port = htons((uint16_t)port);
        return sizeof *v6;
    }
    return 0;
}

/* Fill o from argv; false (with a message in err) on any bad flag. */
static bool parse_options(int argc, char **argv, options *o, char *err, size_t errlen) {
    *o = (options){.host = "127.0.0.1", .port = -1, .dt = 1.0, .max_time = 1000.0};
    for (int i = 1; i < argc; i++) {
        const char *flag = argv[i];
        if (strcmp(flag, "--once") == 0) {
            o->once = true;
            continue;
        }
        if (i + 1 >= argc) {
            snprintf(err, errlen, "%s: missing value or unknown flag", flag);
            return false;
        }
        const char *v = argv[++i];
        uint64_t u = 0;
        bool ok = true;
        if (strcmp(flag, "--port") == 0) {
            ok = parse_u64(v, &u) && u <= 65535;
            o->port = (long)u;
        } else if (strcmp(flag, "--host") == 0) {
            struct sockaddr_storage ss;
            o->host = v;
            ok = parse_addr(v, 0, &ss) > 0;
        } else if (strcmp(flag, "--dt") == 0) {
            ok = parse_double(v, &o->dt) && o->dt > 0;
        } else if (strcmp(flag, "--max-time") == 0) {
            ok = parse_double(v, &o->max_time) && o->max_time > 0;
        } else if (strcmp(flag, "--seed") == 0) {
            ok = o->has_seed = parse_u64(v, &o->seed);
        } else {
            snprintf(err, errlen, "unknown flag %s", flag);
            return false;
        }
        if (!ok) {
            snprintf(err, errlen, "bad value for %s: %s", flag, v);
            return false;
        }
    }
    if (o->port < 0) {
        snprintf(err, errlen, "--port is required");
        return false;
    }
    return true;
}

/* 64 bits of OS entropy from /dev/urandom; false when it cannot be read. */
static bool entropy_seed(uint64_t *seed) {
    FILE *f = fopen("/dev/urandom", "rb");
    if (!f) return false;
    bool ok = fread(seed, sizeof *seed, 1, f) == 1;
    fclose(f);
    return ok;
}

/* === Sockets =============================================================== */

/* Make fd non-blocking; false on failure. */
static bool set_nonblocking(int fd) {
    int fl = fcntl(fd, F_GETFL, 0);
    return fl >= 0 && fcntl(fd, F_SETFL, fl | O_NONBLOCK) == 0;
}

/* A non-blocking listening socket on host:port, or -1 with err filled. */
static int listen_on(const char *host, long port, char *err, size_t errlen) {
    struct sockaddr_storage ss;
    socklen_t len = parse_addr(host, port, &ss);
    int one = 1, fd = len ? socket(ss.ss_family, SOCK_STREAM, 0) : -1;
    if (fd < 0) goto fail;
    setsockopt(fd, SOL_SOCKET, SO_REUSEADDR, &one, sizeof one);
    if (bind(fd, (struct sockaddr *)&ss, len) != 0 || listen(fd, 64) != 0 || !set_nonblocking(fd))
        goto fail;
    return fd;
fail:
    snprintf(err, errlen, "listen on %s:%ld: %s", host, port, len ? strerror(errno) : "bad address");
    if (fd >= 0) close(fd);
    return -1;
}

/* The port a bound socket listens on, or -1. */
static int bound_port(int fd) {
    struct sockaddr_storage ss;
    socklen_t len = sizeof ss;
    if (getsockname(fd, (struct sockaddr *)&ss, &len) != 0) return -1;
    if (ss.ss_family == AF_INET) return ntohs(((struct sockaddr_in *)&ss)->sin_port);
    return ntohs(((struct sockaddr_in6 *)&ss)->sin6_port);
}

/* === Connections =========================================================== */

typedef struct {
    int fd;
    tat_session *session;
    uint8_t *out;     /* queued reply bytes: out[sent .. len) not yet written */
    size_t len, sent, cap;
    bool closing;     /* terminate or EOF seen: flush what is queued, then close */
    bool first;       /* the server's first client (--once) */
} conn;

typedef struct {
    int listen_fd;
    int signal_fd;     /* read end of the self-pipe */
    tat_params params; /* shared by every session */
    tat_rng base;      /* the next connection's stream */
    conn *conns;
    size_t count, cap;
    struct pollfd *pfds; /* 2 + cap entries */
    bool once, accepted_first, first_gone;
} server;

/* Append bytes to c's output queue (moving the unsent bytes to the front first, so
 * a slow reader never grows it past the high-water mark); false when out of memory. */
static bool conn_queue(conn *c, const uint8_t *bytes, size_t n) {
    if (c->sent > 0 && c->len + n > c->cap) {
        memmove(c->out, c->out + c->sent, c->len - c->sent);
        c->len -= c->sent;
        c->sent = 0;
    }
    if (c->len + n > c->cap) {
        size_t cap = c->cap ? c->cap : 1024;
        while (cap < c->len + n) cap *= 2;
        uint8_t *p = realloc(c->out, cap);
        if (!p) return false;
        c->out = p;
        c->cap = cap;
    }
    memcpy(c->out + c->len, bytes, n);
    c->len += n;
    return true;
}

/* Release connection i (swap-removed from the list). */
static void conn_drop(server *sv, size_t i) {
    conn *c = &sv->conns[i];
    if (c->first) sv->first_gone = true;
    close(c->fd);
    tat_session_free(c->session);
    free(c->out);
    sv->conns[i] = sv->conns[--sv->count];
}

/* Room for one more connection (and its pollfd); false when out of memory. */
static bool server_reserve(server *sv) {
    if (sv->count < sv->cap) return true;
    size_t cap = sv->cap ? 2 * sv->cap : 16;
    conn *cs = realloc(sv->conns, cap * sizeof *cs);
    if (!cs) return false;
    sv->conns = cs;
    struct pollfd *ps = realloc(sv->pfds, (cap + 2) * sizeof *ps);
    if (!ps) return false;
    sv->pfds = ps;
    sv->cap = cap;
    return true;
}

/* Accept one client (room reserved by the caller): its session gets a copy of the
 * base stream, the base jumps, and the first output is queued. False when there is
 * nothing (more) to accept. */
static bool accept_one(server *sv) {
    int fd = accept(sv->listen_fd, NULL, NULL);
    if (fd < 0) {
        if (errno != EAGAIN && errno != EWOULDBLOCK && errno != EINTR)
            fprintf(stderr, "tat-server: accept: %s\n", strerror(errno));
        return false;
    }
    int one = 1;
    conn c = {.fd = fd};
    uint8_t first[TAT_FIRST_OUTPUT_LEN];
    size_t n = tat_encode_first_output(first);
    if (!set_nonblocking(fd) || setsockopt(fd, IPPROTO_TCP, TCP_NODELAY, &one, sizeof one) != 0 ||
        !(c.session = tat_session_new(&sv->params, &sv->base)) ||
        !conn_queue(&c, first, n)) {
        fprintf(stderr, "tat-server: dropping a new client: setup failed\n");
        tat_session_free(c.session);
        free(c.out);
        close(fd);
        return true;
    }
    tat_rng_jump(&sv->base);
    c.first = !sv->accepted_first;
    sv->accepted_first = true;
    sv->conns[sv->count++] = c;
    return true;
}

/* Read what the client sent and answer each byte in order; false when the
 * connection is to be dropped now. */
static bool conn_read(conn *c) {
    uint8_t in[READ_CHUNK], reply[TAT_MAX_OUTPUT_LEN];
    ssize_t got = read(c->fd, in, sizeof in);
    if (got < 0) return errno == EAGAIN || errno == EWOULDBLOCK || errno == EINTR;
    if (got == 0) {
        c->closing = true; /* EOF: deliver what is queued, then close */
        return true;
    }
    for (ssize_t i = 0; i < got && !c->closing; i++) {
        bool close_now = false;
        size_t n = tat_session_input(c->session, in[i], reply, &close_now);
        if (close_now) c->closing = true;
        else if (!conn_queue(c, reply, n)) return false;
    }
    return true;
}

/* Write as much of the queue as the socket takes; false on a write error. */
static bool conn_write(conn *c) {
    while (c->sent < c->len) {
        ssize_t put = write(c->fd, c->out + c->sent, c->len - c->sent);
        if (put < 0) return errno == EAGAIN || errno == EWOULDBLOCK || errno == EINTR;
        c->sent += (size_t)put;
    }
    return true;
}

/* === Event loop ============================================================ */

/* The poll set: signal pipe, listener, then each connection. */
static void build_pollset(server *sv) {
    sv->pfds[0] = (struct pollfd){.fd = sv->signal_fd, .events = POLLIN};
    sv->pfds[1] = (struct pollfd){.fd = sv->listen_fd, .events = POLLIN};
    for (size_t i = 0; i < sv->count; i++) {
        conn *c = &sv->conns[i];
        short ev = 0;
        if (!c->closing && c->len - c->sent < OUT_HIGH_WATER) ev |= POLLIN;
        if (c->sent < c->len) ev |= POLLOUT;
        sv->pfds[2 + i] = (struct pollfd){.fd = c->fd, .events = ev};
    }
}

/* Serve one connection after poll; false when it must be dropped. */
static bool serve(conn *c, short revents) {
    if (revents & POLLNVAL) return false;
    if ((revents & (POLLIN | POLLHUP | POLLERR)) && !c->closing && !conn_read(c)) return false;
    if (!conn_write(c)) return false;
    if (c->closing && c->sent == c->len) return false;
    return !((revents & (POLLHUP | POLLERR)) && c->closing);
}

/* Run until a signal arrives or, with --once, the first client is gone. */
static int run(server *sv) {
    for (;;) {
        if (sv->once && sv->first_gone) return 0;
        build_pollset(sv); /* pfds has room: server_reserve ran before each accept */
        size_t polled = sv->count;
        if (poll(sv->pfds, 2 + polled, -1) < 0) {
            if (errno == EINTR) continue;
            fprintf(stderr, "tat-server: poll: %s\n", strerror(errno));
            return 1;
        }
        if (sv->pfds[0].revents) return 0; /* SIGTERM or SIGINT */
        /* Walk backwards: conn_drop swaps the last connection into slot i. */
        for (size_t i = polled; i-- > 0;)
            if (sv->pfds[2 + i].revents && !serve(&sv->conns[i], sv->pfds[2 + i].revents))
                conn_drop(sv, i);
        if (sv->pfds[1].revents & POLLIN)
            while (server_reserve(sv) && accept_one(sv)) {
            }
    }
}

/* === Main ================================================================== */

/* Async-signal-safe: wake the poll loop through the self-pipe. */
static void on_signal(int sig) {
    (void)sig;
    int saved = errno;
    if (write(signal_pipe_wr, "x", 1) < 0) { /* nothing to do: the pipe is full */
    }
    errno = saved;
}

/* Ignore SIGPIPE, route SIGTERM/SIGINT to the self-pipe; returns its read end or -1. */
static int install_signals(void) {
    int fds[2];
    if (pipe(fds) != 0 || !set_nonblocking(fds[0]) || !set_nonblocking(fds[1])) return -1;
    signal_pipe_wr = fds[1];
    struct sigaction sa;
    memset(&sa, 0, sizeof sa);
    sa.sa_handler = SIG_IGN;
    sigaction(SIGPIPE, &sa, NULL);
    sa.sa_handler = on_signal;
    sigemptyset(&sa.sa_mask);
    sigaction(SIGTERM, &sa, NULL);
    sigaction(SIGINT, &sa, NULL);
    return fds[0];
}

/* Close everything the server holds. */
static void server_free(server *sv) {
    while (sv->count > 0) conn_drop(sv, sv->count - 1);
    free(sv->conns);
    free(sv->pfds);
    if (sv->listen_fd >= 0) close(sv->listen_fd);
}

int main(int argc, char **argv) {
    options o;
    char err[256];
    if (argc == 2 && (strcmp(argv[1], "--help") == 0 || strcmp(argv[1], "-h") == 0)) {
        usage(stdout);
        return 0;
    }
    if (!parse_options(argc, argv, &o, err, sizeof err)) {
        fprintf(stderr, "tat-server: %s\n", err);
        usage(stderr);
        return 2;
    }
    server sv = {.listen_fd = -1, .once = o.once};
    if (!tat_params_init(&sv.params, o.dt, o.max_time)) {
        fprintf(stderr, "tat-server: bad --dt or --max-time\n");
        usage(stderr);
        return 2;
    }
    uint64_t seed = o.seed;
    if (!o.has_seed && !entropy_seed(&seed)) {
        fprintf(stderr, "tat-server: cannot read /dev/urandom; pass --seed\n");
        return 1;
    }
    tat_rng_seed(&sv.base, seed);
    sv.signal_fd = install_signals();
    sv.listen_fd = listen_on(o.host, o.port, err, sizeof err);
    if (sv.signal_fd < 0 || sv.listen_fd < 0 || !server_reserve(&sv)) {
        fprintf(stderr, "tat-server: %s\n", sv.listen_fd < 0 ? err : "setup failed");
        server_free(&sv);
        return 1;
    }
    printf("%d\n", bound_port(sv.listen_fd));
    fflush(stdout);
    int rc = run(&sv);
    server_free(&sv);
    return rc;
}
