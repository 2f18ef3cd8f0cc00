/* echo_server.c — the yardstick for the TCP figures: the least a server can do per
 * request. It sends the same 23-byte first output as tat-server, then answers every
 * input byte with 182 fixed bytes (a dense regular output). One client, then exits.
 *
 *   echo_server   (prints its port on the first line of stdout) */
#include <arpa/inet.h>
#include <netinet/in.h>
#include <netinet/tcp.h>
#include <stdio.h>
#include <string.h>
#include <sys/socket.h>
#include <unistd.h>

enum { REPLY = 182, FIRST = 23 };

static int write_all(int fd, const unsigned char *buf, size_t len) {
    while (len > 0) {
        ssize_t n = write(fd, buf, len);
        if (n <= 0) return -1;
        buf += n;
        len -= (size_t)n;
    }
    return 0;
}

int main(void) {
    int listener = socket(AF_INET, SOCK_STREAM, 0);
    struct sockaddr_in addr = {.sin_family = AF_INET, .sin_port = 0};
    addr.sin_addr.s_addr = htonl(INADDR_LOOPBACK);
    socklen_t len = sizeof addr;
    if (listener < 0 || bind(listener, (struct sockaddr *)&addr, sizeof addr) < 0 || listen(listener, 1) < 0 ||
        getsockname(listener, (struct sockaddr *)&addr, &len) < 0) {
        perror("echo_server");
        return 1;
    }
    printf("%d\n", ntohs(addr.sin_port));
    fflush(stdout);
    int fd = accept(listener, NULL, NULL);
    int one = 1;
    setsockopt(fd, IPPROTO_TCP, TCP_NODELAY, &one, sizeof one);
    static unsigned char first[FIRST] = {13, 10, 5}, replies[64 * REPLY];
    unsigned char in[64];
    if (write_all(fd, first, FIRST) < 0) return 1;
    for (;;) {
        ssize_t n = read(fd, in, sizeof in);
        if (n <= 0) break;
        if (write_all(fd, replies, (size_t)n * REPLY) < 0) break;
    }
    close(fd);
    close(listener);
    return 0;
}
