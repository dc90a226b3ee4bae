// A ring of N tasks passing a one-byte token over pipes, as threads of one process or
// as processes, after an idle gap: how much of a hop is the address-space switch when
// the core has just woken (the 30 Hz case) and when it is warm (gap 0).
//
//   gcc -O2 -o /tmp/wake_ring scripts/probes/wake_ring.c -lpthread
//   /tmp/wake_ring MODE N SHARED_PAGES PRIVATE_PAGES ROUNDS GAP_US [CORE...]
//   MODE 0 = threads, 1 = processes; CORE per task (default all on core 0).
//
// Each task, when the token reaches it, reads one byte per page of a frame-sized
// shared region and of its own heap (a stage's working set), then passes the token on.
// Printed: the ring's round trip, p50 and p90 over the rounds after the first tenth.
#define _GNU_SOURCE
#include <pthread.h>
#include <sched.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/mman.h>
#include <sys/wait.h>
#include <time.h>
#include <unistd.h>

#define MAXN 16
static int pipes[MAXN][2];
static int n_tasks, rounds, cores[MAXN];
static volatile char *shared;
static size_t shared_pages, private_pages;

static double now_ns(void) {
    struct timespec t;
    clock_gettime(CLOCK_MONOTONIC, &t);
    return t.tv_sec * 1e9 + t.tv_nsec;
}

static void pin(int core) {
    cpu_set_t s;
    CPU_ZERO(&s);
    CPU_SET(core, &s);
    sched_setaffinity(0, sizeof s, &s);
}

static char *own_heap(void) {
    char *p = malloc(private_pages * 4096 + 4096);
    memset(p, 1, private_pages * 4096 + 4096);
    return p;
}

static unsigned long touch(const char *priv) {
    unsigned long s = 0;
    for (size_t i = 0; i < shared_pages; i++) s += shared[i * 4096 + (i * 64) % 4096];
    for (size_t i = 0; i < private_pages; i++) s += priv[i * 4096 + (i * 64) % 4096];
    return s;
}

static void *task(void *arg) {
    long k = (long)arg;
    pin(cores[k]);
    char *priv = own_heap();
    char c;
    unsigned long s = 0;
    for (int i = 0; i < rounds; i++) {
        if (read(pipes[k - 1][0], &c, 1) != 1) break;
        s += touch(priv);
        if (write(pipes[k % n_tasks][1], &c, 1) != 1) break;
    }
    return (void *)s;
}

static int by_value(const void *a, const void *b) {
    double x = *(const double *)a, y = *(const double *)b;
    return x < y ? -1 : x > y;
}

int main(int argc, char **argv) {
    if (argc < 7) {
        fprintf(stderr, "usage: %s MODE N SHARED_PAGES PRIVATE_PAGES ROUNDS GAP_US [CORE...]\n", argv[0]);
        return 2;
    }
    int processes = atoi(argv[1]);
    n_tasks = atoi(argv[2]);
    shared_pages = atoi(argv[3]);
    private_pages = atoi(argv[4]);
    rounds = atoi(argv[5]);
    int gap_us = atoi(argv[6]);
    if (n_tasks < 2 || n_tasks > MAXN || rounds < 10) {
        fprintf(stderr, "N must be 2..%d and ROUNDS at least 10\n", MAXN);
        return 2;
    }
    for (int k = 0; k < n_tasks; k++) cores[k] = argc > 7 + k ? atoi(argv[7 + k]) : 0;
    size_t len = (shared_pages + 1) * 4096;
    shared = mmap(0, len, PROT_READ | PROT_WRITE, MAP_SHARED | MAP_ANONYMOUS, -1, 0);
    memset((void *)shared, 1, len);
    for (int k = 0; k < n_tasks; k++)
        if (pipe(pipes[k]) != 0) return 1;
    pin(cores[0]);
    pthread_t threads[MAXN];
    pid_t pids[MAXN];
    for (long k = 1; k < n_tasks; k++) {
        if (!processes) {
            pthread_create(&threads[k], 0, task, (void *)k);
        } else if ((pids[k] = fork()) == 0) {
            task((void *)k);
            _exit(0);
        }
    }
    char *priv = own_heap();
    double *rt = malloc(sizeof(double) * rounds);
    char c = 'x';
    unsigned long s = 0;
    for (int i = 0; i < rounds; i++) {
        usleep(gap_us);
        double t0 = now_ns();
        s += touch(priv);
        if (write(pipes[0][1], &c, 1) != 1 || read(pipes[n_tasks - 1][0], &c, 1) != 1) return 1;
        rt[i] = now_ns() - t0;
    }
    int skip = rounds / 10, m = rounds - skip;
    qsort(rt + skip, m, sizeof(double), by_value);
    printf("%s N=%d shared=%zu private=%zu gap=%d us: ring p50 %.1f us, p90 %.1f us (%lu)\n",
           processes ? "processes" : "threads  ", n_tasks, shared_pages, private_pages, gap_us,
           rt[skip + m / 2] / 1000, rt[skip + m * 9 / 10] / 1000, s & 1);
    for (int k = 1; k < n_tasks; k++) {
        if (!processes) pthread_join(threads[k], 0);
        else waitpid(pids[k], 0, 0);
    }
    return 0;
}
