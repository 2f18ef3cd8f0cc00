/* server.c — tat-server: TAT sessions over TCP (docs/protocol.md).
 *
 *   tat-server --port P [--host 127.0.0.1] [--dt 1.0] [--seed S] [--max-time 1000]
 *              [--max-connections 64] [--rollout-budget 0] [--once]
 *
 * One single-threaded poll() loop serves up to --max-connections connections (one
 * more is accepted and closed at once, before its first output); each owns a
 * tat_conn (conn.h: its session, input buffer and output queue) and a PRNG stream:
 * a copy of the base stream, which is then jumped, so with --seed the n-th
 * connection's stream is reproducible. Input bytes may be pipelined; each turn of
 * the loop handles at most TURN_BUDGET work of each connection (an input plus the
 * steps it simulated), so a client pipelining rollouts delays the others by one
 * turn, not by all of them. When accept() runs out of descriptors or memory the
 * listener rests ACCEPT_PAUSE_MS instead of spinning. This file is the only place
 * that logs or decides to exit. */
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
#include <sys/resource.h>
#include <sys/socket.h>
#include <time.h>
#include <unistd.h>

#include "conn.h"

enum {
    TURN_BUDGET = 4096,      /* work per connection per turn: inputs + steps (conn.h) */
    ACCEPTS_PER_TURN = 64,   /* new connections taken per turn, so a flood cannot starve */
    ACCEPT_PAUSE_MS = 100,   /* the listener's rest after accept() ran out of resources */
    LOG_INTERVAL_MS = 1000,  /* at most one line per kind of trouble per interval */
    FDS_RESERVED = 8,        /* descriptors besides the connections': stdio, pipe, listener */
    DEFAULT_MAX_CONNECTIONS = 64,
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
    uint64_t max_connections; /* --max-connections: connections served at once */
    uint64_t rollout_budget;  /* --rollout-budget: steps per rollout, 0 none */
} options;

/* Print the usage line to f. */
static void usage(FILE *f) {
    fprintf(f, "usage: tat-server --port P [--host 127.0.0.1] [--dt 1.0] [--seed S]"
               " [--max-time 1000] [--max-connections 64] [--rollout-budget 0] [--once]\n");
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
    *o = (options){.host = "127.0.0.1", .port = -1, .dt = 1.0, .max_time = 1000.0,
                   .max_connections = DEFAULT_MAX_CONNECTIONS};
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
        } else if (strcmp(flag, "--max-connections") == 0) {
            ok = parse_u64(v, &o->max_connections) && o->max_connections >= 1 && o->max_connections <= 1000000;
        } else if (strcmp(flag, "--rollout-budget") == 0) {
            ok = parse_u64(v, &o->rollout_budget) && o->rollout_budget <= UINT32_MAX;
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

/* === Logging =============================================================== */

/* One kind of trouble that can repeat as fast as clients make it: logged at most
 * once per LOG_INTERVAL_MS, the next line counting what was left out. */
typedef struct {
    struct timespec next; /* no line before then */
    unsigned long quiet;  /* events not logged since the last line */
} log_limit;

/* Monotonic now. */
static struct timespec now(void) {
    struct timespec t;
    clock_gettime(CLOCK_MONOTONIC, &t);
    return t;
}

/* t + ms. */
static struct timespec after_ms(struct timespec t, long ms) {
    t.tv_sec += ms / 1000;
    t.tv_nsec += (ms % 1000) * 1000000L;
    if (t.tv_nsec >= 1000000000L) {
        t.tv_sec++;
        t.tv_nsec -= 1000000000L;
    }
    return t;
}

/* Milliseconds from a to b, rounded up; <= 0 when b is not after a. */
static long ms_between(struct timespec a, struct timespec b) {
    long long ns = (long long)(b.tv_sec - a.tv_sec) * 1000000000LL + (b.tv_nsec - a.tv_nsec);
    return ns <= 0 ? 0 : (long)((ns + 999999) / 1000000);
}

/* Log "tat-server: <line>" unless a line of this kind went out less than
 * LOG_INTERVAL_MS ago (then it is only counted). */
static void log_limited(log_limit *l, const char *line) {
    struct timespec t = now();
    if (ms_between(t, l->next) > 0) {
        l->quiet++;
        return;
    }
    if (l->quiet) fprintf(stderr, "tat-server: %s (%lu more since the last such line)\n", line, l->quiet);
    else fprintf(stderr, "tat-server: %s\n", line);
    l->quiet = 0;
    l->next = after_ms(t, LOG_INTERVAL_MS);
}

/* === Connections =========================================================== */

typedef struct {
    int fd;
    tat_conn io;  /* session, unread input, unsent replies */
    bool eof;     /* the client's EOF: flush what is queued, then close */
    bool first;   /* the server's first client (--once) */
} conn;

typedef struct {
    int listen_fd;
    int signal_fd;     /* read end of the self-pipe */
    tat_params params; /* shared by every session */
    uint32_t rollout_budget;
    tat_rng base;      /* the next connection's stream */
    conn *conns;
    size_t count, cap, max_conns;
    struct pollfd *pfds; /* 2 + cap entries */
    bool once, accepted_first, first_gone;
    bool accept_paused;          /* the listener rests until accept_resume */
    struct timespec accept_resume;
    unsigned long accept_failures; /* failed accepts since the last success */
    log_limit refusals, accept_errors, accept_recoveries, setup_errors;
} server;

/* Release connection i (swap-removed from the list). A descriptor is free again, so a
 * listener resting after running out of them is polled at once. */
static void conn_drop(server *sv, size_t i) {
    conn *c = &sv->conns[i];
    if (c->first) sv->first_gone = true;
    close(c->fd);
    tat_conn_free(&c->io);
    sv->conns[i] = sv->conns[--sv->count];
    sv->accept_paused = false;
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

/* === Accepting ============================================================= */

typedef enum { ACCEPT_MORE, ACCEPT_DONE } accept_step;

/* accept() errors that concern one pending connection (Linux passes the network's
 * own errors through accept): the next one may be fine. */
static bool per_connection_error(int err) {
    switch (err) {
    case EINTR: case ECONNABORTED: case EPROTO: case EPERM: case ENETDOWN: case ENOPROTOOPT:
    case EHOSTDOWN: case EHOSTUNREACH: case EOPNOTSUPP: case ENETUNREACH:
#ifdef ENONET
    case ENONET:
#endif
        return true;
    default:
        return false;
    }
}

/* The listener rests ACCEPT_PAUSE_MS after accept failed for want of resources
 * (EMFILE, ENFILE, ENOBUFS, ENOMEM, or anything unexpected): it stays readable, so
 * retrying at once would spin. One line per episode of failures, rate limited. */
static void accept_pause(server *sv, const char *why) {
    sv->accept_paused = true;
    sv->accept_resume = after_ms(now(), ACCEPT_PAUSE_MS);
    if (sv->accept_failures++ > 0) return;
    char line[200];
    snprintf(line, sizeof line, "accept: %s; pausing accepts %d ms at a time until one succeeds",
             why, ACCEPT_PAUSE_MS);
    log_limited(&sv->accept_errors, line);
}

/* A successful accept ends an episode of failures (and says so, rate limited). */
static void accept_recovered(server *sv) {
    if (sv->accept_failures == 0) return;
    char line[120];
    snprintf(line, sizeof line, "accepting again after %lu failed accepts", sv->accept_failures);
    log_limited(&sv->accept_recoveries, line);
    sv->accept_failures = 0;
}

/* Close a connection over the --max-connections cap before its first output: the
 * client reads EOF where the 23 bytes would be. Logged at most once a second. */
static void refuse(server *sv, int fd) {
    close(fd);
    char line[160];
    snprintf(line, sizeof line, "refused a connection: %zu open, --max-connections %zu", sv->count,
             sv->max_conns);
    log_limited(&sv->refusals, line);
}

/* Set up an accepted fd as connection number count: its session gets a copy of the
 * base stream, the base jumps, and the first output is queued. */
static void admit(server *sv, int fd) {
    int one = 1;
    conn c = {.fd = fd};
    if (!set_nonblocking(fd) || setsockopt(fd, IPPROTO_TCP, TCP_NODELAY, &one, sizeof one) != 0 ||
        !tat_conn_init(&c.io, &sv->params, &sv->base, sv->rollout_budget)) {
        log_limited(&sv->setup_errors, "dropping a new client: setup failed");
        close(fd);
        return;
    }
    tat_rng_jump(&sv->base);
    c.first = !sv->accepted_first;
    sv->accepted_first = true;
    sv->conns[sv->count++] = c;
}

/* Accept one pending client; ACCEPT_DONE when there is nothing (more) to take now. */
static accept_step accept_one(server *sv) {
    if (!server_reserve(sv)) {
        accept_pause(sv, strerror(ENOMEM));
        return ACCEPT_DONE;
    }
    int fd = accept(sv->listen_fd, NULL, NULL);
    if (fd < 0) {
        int err = errno;
        if (err == EAGAIN || err == EWOULDBLOCK) return ACCEPT_DONE;
        if (per_connection_error(err)) return ACCEPT_MORE;
        accept_pause(sv, strerror(err));
        return ACCEPT_DONE;
    }
    accept_recovered(sv);
    if (sv->count >= sv->max_conns) refuse(sv, fd);
    else admit(sv, fd);
    return ACCEPT_MORE;
}

/* Take at most ACCEPTS_PER_TURN pending clients. */
static void accept_some(server *sv) {
    for (int i = 0; i < ACCEPTS_PER_TURN && accept_one(sv) == ACCEPT_MORE; i++) {
    }
}

/* === Reading and writing =================================================== */

/* Read what the client sent into its input buffer; false when the connection is to
 * be dropped now. */
static bool conn_read(conn *c) {
    size_t room = 0;
    uint8_t *space = tat_conn_in_space(&c->io, &room);
    ssize_t got = read(c->fd, space, room);
    if (got < 0) return errno == EAGAIN || errno == EWOULDBLOCK || errno == EINTR;
    if (got == 0) c->eof = true; /* deliver what is queued, then close */
    else tat_conn_in_added(&c->io, (size_t)got);
    return true;
}

/* Write as much of the queue as the socket takes; false on a write error. */
static bool conn_write(conn *c) {
    size_t n = 0;
    const uint8_t *p = tat_conn_unsent(&c->io, &n);
    while (n > 0) {
        ssize_t put = write(c->fd, p, n);
        if (put < 0) return errno == EAGAIN || errno == EWOULDBLOCK || errno == EINTR;
        tat_conn_sent(&c->io, (size_t)put);
        p = tat_conn_unsent(&c->io, &n);
    }
    return true;
}

/* True when the connection takes no more input: EOF or terminate. */
static bool conn_closing(const conn *c) { return c->eof || c->io.terminated; }

/* Bytes queued and not yet written. */
static size_t conn_unsent(const conn *c) {
    size_t n = 0;
    tat_conn_unsent(&c->io, &n);
    return n;
}

/* === Event loop ============================================================ */

/* The poll set: signal pipe, listener (unless resting), then each connection; true
 * when some connection has input to handle without waiting. */
static bool build_pollset(server *sv) {
    if (sv->accept_paused && ms_between(now(), sv->accept_resume) == 0) sv->accept_paused = false;
    sv->pfds[0] = (struct pollfd){.fd = sv->signal_fd, .events = POLLIN};
    sv->pfds[1] = (struct pollfd){.fd = sv->accept_paused ? -1 : sv->listen_fd, .events = POLLIN};
    bool ready = false;
    for (size_t i = 0; i < sv->count; i++) {
        conn *c = &sv->conns[i];
        size_t unsent = conn_unsent(c);
        short ev = 0;
        if (!c->eof && tat_conn_wants_input(&c->io) && unsent < c->io.high_water) ev |= POLLIN;
        if (unsent > 0) ev |= POLLOUT;
        sv->pfds[2 + i] = (struct pollfd){.fd = c->fd, .events = ev};
        ready = ready || tat_conn_ready(&c->io);
    }
    return ready;
}

/* poll()'s timeout: 0 when input waits, the listener's rest, or forever. */
static int poll_timeout(const server *sv, bool ready) {
    if (ready) return 0;
    return sv->accept_paused ? (int)ms_between(now(), sv->accept_resume) : -1;
}

/* Serve one connection for a turn; false when it must be dropped. */
static bool serve(conn *c, short revents) {
    if (revents & POLLNVAL) return false;
    bool reading = !c->eof && tat_conn_wants_input(&c->io);
    if (reading && (revents & (POLLIN | POLLHUP | POLLERR)) && !conn_read(c)) return false;
    if (!tat_conn_consume(&c->io, TURN_BUDGET) || !conn_write(c)) return false;
    if (conn_closing(c) && conn_unsent(c) == 0) return false;
    return !((revents & (POLLHUP | POLLERR)) && conn_closing(c));
}

/* Run until a signal arrives or, with --once, the first client is gone. */
static int run(server *sv) {
    for (;;) {
        if (sv->once && sv->first_gone) return 0;
        bool ready = build_pollset(sv); /* pfds has room: server_reserve ran before each accept */
        size_t polled = sv->count;
        if (poll(sv->pfds, 2 + polled, poll_timeout(sv, ready)) < 0) {
            if (errno == EINTR) continue;
            fprintf(stderr, "tat-server: poll: %s\n", strerror(errno));
            return 1;
        }
        if (sv->pfds[0].revents) return 0; /* SIGTERM or SIGINT */
        /* Walk backwards: conn_drop swaps the last connection into slot i. */
        for (size_t i = polled; i-- > 0;) {
            short revents = sv->pfds[2 + i].revents;
            if ((revents || tat_conn_ready(&sv->conns[i].io)) && !serve(&sv->conns[i], revents))
                conn_drop(sv, i);
        }
        if (sv->pfds[1].revents & POLLIN) accept_some(sv);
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

/* A note on stderr when the open-file limit cannot hold --max-connections
 * connections: accepts will then rest whenever descriptors run out. */
static void note_fd_limit(size_t max_conns) {
    struct rlimit rl;
    if (getrlimit(RLIMIT_NOFILE, &rl) != 0 || rl.rlim_cur == RLIM_INFINITY) return;
    if (rl.rlim_cur >= (rlim_t)max_conns + FDS_RESERVED) return;
    fprintf(stderr, "tat-server: note: the open-file limit (%llu) is below --max-connections %zu + %d;"
                    " accepts pause while descriptors run out\n",
            (unsigned long long)rl.rlim_cur, max_conns, FDS_RESERVED);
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
    server sv = {.listen_fd = -1, .once = o.once, .max_conns = (size_t)o.max_connections,
                 .rollout_budget = (uint32_t)o.rollout_budget};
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
    note_fd_limit(sv.max_conns);
    printf("%d\n", bound_port(sv.listen_fd));
    fflush(stdout);
    int rc = run(&sv);
    server_free(&sv);
    return rc;
}
