/* test_server.c — tat-server end to end on 127.0.0.1: the port line, the first
 * output, pipelining, independent connections, disconnects, terminate, seeds,
 * --once, bad flags and SIGTERM. The binary is build/tat-server (make runs the
 * tests from sim/) or $TAT_SERVER. Every wait is bounded. */
#include "test.h"

#include <arpa/inet.h>
#include <errno.h>
#include <fcntl.h>
#include <netinet/in.h>
#include <poll.h>
#include <signal.h>
#include <sys/socket.h>
#include <sys/time.h>
#include <sys/types.h>
#include <sys/wait.h>
#include <time.h>
#include <unistd.h>

#include "check.h"
#include "encode.h"

enum { TIMEOUT_MS = 5000 };

/* Inside scenarios: fail with the condition and line instead of returning. */
#define STR2_(x) #x
#define STR_(x) STR2_(x)
#define CHECK(cond) do { if (!(cond)) return "line " STR_(__LINE__) ": " #cond; } while (0)

typedef struct {
    pid_t pid;
    int port;
} server_proc;

/* === Processes ============================================================= */

static const char *server_path(void) {
    const char *p = getenv("TAT_SERVER");
    return p && *p ? p : "build/tat-server";
}

/* Read the first stdout line (the port) with a timeout; -1 on failure. */
static int read_port_line(int fd) {
    char line[32];
    size_t n = 0;
    while (n + 1 < sizeof line) {
        struct pollfd pf = {.fd = fd, .events = POLLIN};
        if (poll(&pf, 1, TIMEOUT_MS) <= 0 || read(fd, line + n, 1) != 1) return -1;
        if (line[n] == '\n') break;
        n++;
    }
    line[n] = '\0';
    return n > 0 ? atoi(line) : -1;
}

/* Start tat-server with `args` (NULL-terminated, after the program name); with
 * want_port, read the port it prints. stderr goes to /dev/null when quiet. */
static bool server_start(server_proc *sp, const char *const *args, bool want_port, bool quiet) {
    int pipefd[2];
    if (pipe(pipefd) != 0) return false;
    const char *argv[16] = {server_path()};
    for (int i = 0; args[i] && i < 14; i++) argv[i + 1] = args[i];
    sp->pid = fork();
    if (sp->pid == 0) {
        dup2(pipefd[1], STDOUT_FILENO);
        if (quiet) {
            int devnull = open("/dev/null", O_WRONLY);
            if (devnull >= 0) dup2(devnull, STDERR_FILENO);
        }
        close(pipefd[0]);
        close(pipefd[1]);
        execv(argv[0], (char *const *)argv);
        _exit(127);
    }
    close(pipefd[1]);
    sp->port = want_port && sp->pid > 0 ? read_port_line(pipefd[0]) : 0;
    close(pipefd[0]);
    return sp->pid > 0 && (!want_port || sp->port > 0);
}

/* Wait for the server to exit; its exit code, or -1 (after killing it) on timeout. */
static int server_wait(server_proc *sp) {
    for (int waited = 0; waited < TIMEOUT_MS; waited += 10) {
        int status = 0;
        pid_t r = waitpid(sp->pid, &status, WNOHANG);
        if (r == sp->pid) return WIFEXITED(status) ? WEXITSTATUS(status) : 128 + WTERMSIG(status);
        if (r < 0) return -1;
        nanosleep(&(struct timespec){0, 10 * 1000 * 1000}, NULL);
    }
    kill(sp->pid, SIGKILL);
    waitpid(sp->pid, NULL, 0);
    return -1;
}

/* SIGTERM the server and reap it; its exit code. */
static int server_stop(server_proc *sp) {
    if (sp->pid <= 0) return -1;
    kill(sp->pid, SIGTERM);
    return server_wait(sp);
}

/* === Sockets =============================================================== */

/* A blocking connection to 127.0.0.1:port with receive/send timeouts; -1 on error. */
static int dial(int port) {
    int fd = socket(AF_INET, SOCK_STREAM, 0);
    if (fd < 0) return -1;
    struct timeval tv = {TIMEOUT_MS / 1000, 0};
    setsockopt(fd, SOL_SOCKET, SO_RCVTIMEO, &tv, sizeof tv);
    setsockopt(fd, SOL_SOCKET, SO_SNDTIMEO, &tv, sizeof tv);
    struct sockaddr_in a = {.sin_family = AF_INET, .sin_port = htons((uint16_t)port)};
    inet_pton(AF_INET, "127.0.0.1", &a.sin_addr);
    if (connect(fd, (struct sockaddr *)&a, sizeof a) != 0) {
        close(fd);
        return -1;
    }
    return fd;
}

static bool write_all(int fd, const void *buf, size_t n) {
    const uint8_t *p = buf;
    while (n > 0) {
        ssize_t w = write(fd, p, n);
        if (w <= 0) return false;
        p += w;
        n -= (size_t)w;
    }
    return true;
}

static bool read_exact(int fd, uint8_t *buf, size_t n) {
    while (n > 0) {
        ssize_t r = read(fd, buf, n);
        if (r <= 0) return false;
        buf += r;
        n -= (size_t)r;
    }
    return true;
}

/* Read one regular output; its length, 0 on failure. */
static size_t read_reply(int fd, uint8_t buf[TAT_MAX_OUTPUT_LEN]) {
    if (!read_exact(fd, buf, TAT_HEADER_LEN)) return 0;
    if (buf[TAT_OFF_FLAGS] & TAT_FLAG_SPARSE) {
        if (!read_exact(fd, buf + TAT_HEADER_LEN, 2)) return 0;
        unsigned n = tat_get_u16(buf + TAT_OFF_SPARSE_COUNT);
        if (n > TAT_SPARSE_MAX) return 0;
    }
    size_t len = check_output_len(buf), have = buf[TAT_OFF_FLAGS] & TAT_FLAG_SPARSE ? 15 : 13;
    return read_exact(fd, buf + have, len - have) ? len : 0;
}

/* True when the peer closed: read returns 0 (or a reset) within the timeout. */
static bool reads_eof(int fd) {
    uint8_t b;
    ssize_t r = read(fd, &b, 1);
    return r == 0 || (r < 0 && errno == ECONNRESET);
}

/* Connect and check the 23-byte first output; the fd or -1. */
static int dial_checked(int port) {
    int fd = dial(port);
    uint8_t got[TAT_FIRST_OUTPUT_LEN], want[TAT_FIRST_OUTPUT_LEN];
    tat_encode_first_output(want);
    if (fd >= 0 && (!read_exact(fd, got, sizeof got) || memcmp(got, want, sizeof got) != 0)) {
        close(fd);
        return -1;
    }
    return fd;
}

/* Send `n` copies of `in` in one write and read the n replies into out (may be NULL). */
static bool exchange(int fd, uint8_t in, int n, uint8_t (*out)[TAT_MAX_OUTPUT_LEN], size_t *lens) {
    uint8_t buf[256], reply[TAT_MAX_OUTPUT_LEN];
    if (n > (int)sizeof buf) return false;
    memset(buf, in, (size_t)n);
    if (!write_all(fd, buf, (size_t)n)) return false;
    for (int i = 0; i < n; i++) {
        size_t len = read_reply(fd, out ? out[i] : reply);
        if (len == 0 || check_output(out ? out[i] : reply, len) != NULL) return false;
        if (lens) lens[i] = len;
    }
    return true;
}

static float gold_of(const uint8_t *m) { return tat_get_f32(m + TAT_OFF_GOLD); }

/* === Scenarios ============================================================= */

static uint8_t replies[2][256][TAT_MAX_OUTPUT_LEN];
static size_t reply_lens[2][256];

static const char *pipelined_idles(int port) {
    int fd = dial_checked(port);
    CHECK(fd >= 0);
    bool ok = exchange(fd, 0x00, 64, replies[0], reply_lens[0]);
    close(fd);
    CHECK(ok);
    for (int i = 0; i < 5; i++) CHECK(gold_of(replies[0][i]) == 30.0f + 3.0f * (float)(i + 1));
    bool over = false;
    for (int i = 0; i < 64; i++) {
        uint8_t flags = replies[0][i][TAT_OFF_FLAGS];
        CHECK(!over || (flags & TAT_FLAG_REJECTED)); /* after the end, all rejected */
        over = over || (flags & (TAT_FLAG_TERMINAL | TAT_FLAG_TRUNCATED));
    }
    return NULL;
}

static const char *independent_connections(int port) {
    int a = dial_checked(port), b = dial_checked(port);
    CHECK(a >= 0 && b >= 0);
    uint8_t ra[TAT_MAX_OUTPUT_LEN], rb[TAT_MAX_OUTPUT_LEN];
    CHECK(write_all(a, "\x02\x05", 2)); /* move to [7, 6], build a house */
    CHECK(read_reply(a, ra) && read_reply(a, ra));
    CHECK(exchange(b, 0x00, 1, &rb, NULL));
    CHECK(gold_of(rb) == 33.0f && rb[TAT_OFF_TARGET_X] == 6 && tat_get_u16(rb + TAT_OFF_SPARSE_COUNT) == 1);
    CHECK(exchange(a, 0x00, 1, &ra, NULL));
    CHECK(ra[TAT_OFF_TARGET_X] == 7 && tat_get_u16(ra + TAT_OFF_SPARSE_COUNT) == 2);
    CHECK(gold_of(ra) == 30.0f + 3 - 10 + 5 + 5);
    close(a);
    close(b);
    return NULL;
}

static const char *disconnect_mid_episode(int port) {
    int a = dial_checked(port), b = dial_checked(port);
    CHECK(a >= 0 && b >= 0);
    uint8_t r[TAT_MAX_OUTPUT_LEN];
    CHECK(write_all(a, "\0\0\0\0\0\0\0\0\0\0", 10));
    CHECK(read_reply(a, r) && read_reply(a, r) && read_reply(a, r));
    close(a); /* unread replies: the server sees a reset or a failed write */
    CHECK(exchange(b, 0x00, 20, NULL, NULL));
    int c = dial_checked(port);
    CHECK(c >= 0);
    CHECK(exchange(c, 0x00, 1, &r, NULL) && gold_of(r) == 33.0f);
    CHECK(exchange(b, 0x00, 1, &r, NULL));
    close(b);
    close(c);
    return NULL;
}

static const char *terminate_and_half_close(int port) {
    int a = dial_checked(port), b = dial_checked(port);
    CHECK(a >= 0 && b >= 0);
    uint8_t r[TAT_MAX_OUTPUT_LEN];
    CHECK(write_all(a, "\x00\x80\x00", 3)); /* the byte after terminate is ignored */
    CHECK(read_reply(a, r));
    CHECK(reads_eof(a));
    CHECK(write_all(b, "\0\0\0\0\0", 5));
    CHECK(shutdown(b, SHUT_WR) == 0); /* replies still arrive after our EOF */
    for (int i = 0; i < 5; i++) CHECK(read_reply(b, r));
    CHECK(reads_eof(b));
    close(a);
    close(b);
    return NULL;
}

/* 40 idles on one new connection into replies[k]. */
static const char *forty_idles(int port, int k) {
    int fd = dial_checked(port);
    CHECK(fd >= 0);
    bool ok = exchange(fd, 0x00, 40, replies[k], reply_lens[k]);
    close(fd);
    CHECK(ok);
    return NULL;
}

/* Whether replies[0] and replies[1] hold the same 40 messages. */
static bool same_forty(void) {
    for (int i = 0; i < 40; i++)
        if (reply_lens[0][i] != reply_lens[1][i] || memcmp(replies[0][i], replies[1][i], reply_lens[0][i]))
            return false;
    return true;
}

/* === Tests ================================================================= */

/* Start a server with args, run a scenario against it, stop it; NULL or a reason. */
static const char *with_server(const char *const *args, const char *(*scenario)(int port)) {
    server_proc sp;
    if (!server_start(&sp, args, true, false)) {
        if (sp.pid > 0) server_stop(&sp);
        return "tat-server did not start (is build/tat-server built?)";
    }
    const char *err = scenario(sp.port);
    int rc = server_stop(&sp);
    return err ? err : rc == 0 ? NULL : "tat-server did not exit 0 on SIGTERM";
}

static const char *const SEEDED[] = {"--port", "0", "--seed", "1", NULL};

#define ASSERT_OK(expr)                                       \
    do {                                                      \
        const char *why_ = (expr);                            \
        if (why_) FAIL_("%s", why_);                          \
    } while (0)

TEST(first_output_and_64_pipelined_idles) { ASSERT_OK(with_server(SEEDED, pipelined_idles)); }

TEST(connections_are_independent) { ASSERT_OK(with_server(SEEDED, independent_connections)); }

TEST(a_disconnect_disturbs_nobody) { ASSERT_OK(with_server(SEEDED, disconnect_mid_episode)); }

TEST(terminate_and_half_close) { ASSERT_OK(with_server(SEEDED, terminate_and_half_close)); }

TEST(seed_reproduces_the_first_connection) {
    static const char *const args[] = {"--port", "0", "--seed", "42", NULL};
    server_proc sp;
    ASSERT(server_start(&sp, args, true, false));
    const char *err = forty_idles(sp.port, 0);
    if (!err) err = forty_idles(sp.port, 1); /* the second connection: a jumped stream */
    bool second_differs = !err && !same_forty();
    ASSERT_EQ_INT(server_stop(&sp), 0);
    ASSERT_OK(err);
    ASSERT(second_differs);
    ASSERT(server_start(&sp, args, true, false));
    err = forty_idles(sp.port, 1);
    ASSERT_EQ_INT(server_stop(&sp), 0);
    ASSERT_OK(err);
    ASSERT(same_forty());
}

TEST(once_exits_zero_after_the_first_client) {
    static const char *const args[] = {"--port", "0", "--once", "--dt", "0.5", "--max-time", "30", NULL};
    server_proc sp;
    ASSERT(server_start(&sp, args, true, false));
    int fd = dial_checked(sp.port);
    bool ok = fd >= 0 && write_all(fd, "\x00\x80", 2);
    uint8_t r[TAT_MAX_OUTPUT_LEN];
    ok = ok && read_reply(fd, r) && tat_get_f32(r + TAT_OFF_REWARD) == 0.5f && reads_eof(fd);
    if (fd >= 0) close(fd);
    ASSERT_EQ_INT(server_wait(&sp), 0);
    ASSERT(ok);
}

TEST(bad_flags_exit_2) {
    static const char *const cases[][6] = {
        {"--bogus", NULL},          {"--port", NULL},          {"--port", "x", NULL},
        {"--port", "70000", NULL},  {"--dt", "1", NULL},       {"--port", "0", "--dt", "0", NULL},
        {"--port", "0", "--dt", "nan", NULL}, {"--port", "0", "--max-time", "-1", NULL},
        {"--port", "0", "--seed", "-3", NULL}, {"--port", "0", "--host", "localhost", NULL},
        {"--port", "0", "--max-connections", "0", NULL}, {"--port", "0", "--max-connections", "x", NULL},
        {"--port", "0", "--rollout-budget", "-1", NULL}, {"--port", "0", "--rollout-budget", "4294967296", NULL},
    };
    for (size_t i = 0; i < sizeof cases / sizeof *cases; i++) {
        server_proc sp;
        ASSERT(server_start(&sp, cases[i], false, true));
        int rc = server_wait(&sp);
        if (rc != 2) FAIL_("case %zu (%s %s): exit %d, expected 2", i, cases[i][0],
                           cases[i][1] ? cases[i][1] : "", rc);
    }
}

TEST(sigterm_with_a_client_connected) {
    server_proc sp;
    ASSERT(server_start(&sp, SEEDED, true, false));
    int fd = dial_checked(sp.port);
    uint8_t r[TAT_MAX_OUTPUT_LEN];
    bool ok = fd >= 0 && exchange(fd, 0x00, 1, &r, NULL);
    ASSERT_EQ_INT(server_stop(&sp), 0);
    ok = ok && reads_eof(fd);
    if (fd >= 0) close(fd);
    ASSERT(ok);
}

int main(void) {
    signal(SIGPIPE, SIG_IGN);
    return RUN_TESTS();
}
