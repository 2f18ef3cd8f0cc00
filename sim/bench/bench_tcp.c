/* bench_tcp.c — requests/s against a TAT-protocol server on 127.0.0.1: one request
 * at a time, and pipelined with D requests in flight. Inputs are episodes of
 * "reset, then 19 idles", so the game stays in its early, cheap part and never
 * runs into rejected inputs. Pipelined means rounds of D inputs sent in one write,
 * then their D replies read. Prints one JSON object.
 *
 * With the pattern "rejected" every input is action id 10, which the server rejects
 * without simulating: what is left is the server's own cost per request (poll, read,
 * encode, write), the figure to hold against the echo server.
 *
 *   bench_tcp PORT [requests=20000] [episodes|rejected] */
#include <arpa/inet.h>
#include <netinet/in.h>
#include <netinet/tcp.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/socket.h>
#include <time.h>
#include <unistd.h>

typedef struct {
    int fd;
    unsigned char buf[1 << 16];
    size_t start, end;
} conn;

static double now_s(void) {
    struct timespec ts;
    clock_gettime(CLOCK_MONOTONIC, &ts);
    return (double)ts.tv_sec + ts.tv_nsec * 1e-9;
}

/* Make at least `need` bytes available in the buffer. */
static int fill(conn *c, size_t need) {
    if (c->end - c->start >= need) return 0;
    memmove(c->buf, c->buf + c->start, c->end - c->start);
    c->end -= c->start;
    c->start = 0;
    while (c->end < need) {
        ssize_t n = read(c->fd, c->buf + c->end, sizeof c->buf - c->end);
        if (n <= 0) return -1;
        c->end += (size_t)n;
    }
    return 0;
}

/* Consume one regular output: 13 header bytes, then dense 169 or sparse 2 + 3n. */
static int read_reply(conn *c) {
    if (fill(c, 13)) return -1;
    size_t len = 182;
    if (c->buf[c->start + 12] & 2) {
        if (fill(c, 15)) return -1;
        len = 15 + 3u * ((unsigned)c->buf[c->start + 13] << 8 | c->buf[c->start + 14]);
    }
    if (fill(c, len)) return -1;
    c->start += len;
    return 0;
}

static int rejected_pattern;

static unsigned char input_at(long i) {
    if (rejected_pattern) return 10;
    return i % 20 == 0 ? (unsigned char)(1 << 5) : 0;
}

/* Rounds of `depth` inputs in one write, then their `depth` replies. */
static double run(conn *c, long requests, int depth) {
    long done = 0;
    double start = now_s();
    while (done < requests) {
        unsigned char out[64];
        int n = 0;
        for (; n < depth; n++) out[n] = input_at(done + n);
        if (write(c->fd, out, (size_t)n) != n) return -1;
        for (int i = 0; i < n; i++)
            if (read_reply(c)) return -1;
        done += n;
    }
    return done / (now_s() - start);
}

int main(int argc, char **argv) {
    if (argc < 2) {
        fprintf(stderr, "usage: bench_tcp PORT [requests] [episodes|rejected]\n");
        return 2;
    }
    long requests = argc > 2 ? atol(argv[2]) : 20000;
    rejected_pattern = argc > 3 && strcmp(argv[3], "rejected") == 0;
    conn *c = calloc(1, sizeof *c);
    c->fd = socket(AF_INET, SOCK_STREAM, 0);
    struct sockaddr_in addr = {.sin_family = AF_INET, .sin_port = htons((uint16_t)atoi(argv[1]))};
    addr.sin_addr.s_addr = htonl(INADDR_LOOPBACK);
    if (connect(c->fd, (struct sockaddr *)&addr, sizeof addr) < 0) {
        perror("bench_tcp: connect");
        return 1;
    }
    int one = 1;
    setsockopt(c->fd, IPPROTO_TCP, TCP_NODELAY, &one, sizeof one);
    if (fill(c, 23)) return 1;
    c->start += 23;
    run(c, requests / 10, 1); /* warm up */
    double one_at_a_time = run(c, requests, 1);
    double depth8 = run(c, requests * 4, 8);
    double depth64 = run(c, requests * 8, 64);
    printf("{\"requests\": %ld, \"one_at_a_time_per_s\": %.0f, \"pipelined_8_per_s\": %.0f, "
           "\"pipelined_64_per_s\": %.0f}\n", requests, one_at_a_time, depth8, depth64);
    close(c->fd);
    free(c);
    return one_at_a_time > 0 && depth8 > 0 && depth64 > 0 ? 0 : 1;
}
