/* A C client of a live flight, on the generated header alone.
 *
 * iceoryx2's C binding for 0.10 is not on crates.io (docs/nodes.md), so this
 * reads a stream the way the keeper keeps it: every sample its iceoryx2
 * subscriber received, appended raw to <out>/spool/<stream>.bin, one
 * sizeof(record) each. It follows the file as the flight writes it, checks
 * each sample's schema version and checksum as hoverguard's own consumers
 * do, and prints one CSV line a sample.
 *
 *     cc -std=c11 -I shm_schemas/generated examples/c/spool_tail.c -o spool_tail
 *     ./spool_tail OUT truth|pose UNTIL_TICK [SECONDS]
 *
 * Exit 0 once a sample of UNTIL_TICK (or later) came with none refused, 1 if
 * any was refused or SECONDS (default 60) passed first, 2 on bad arguments.
 */
#define _POSIX_C_SOURCE 200809L
#include "hoverguard_schemas.h"

#include <errno.h>
#include <fcntl.h>
#include <inttypes.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>
#include <unistd.h>

typedef union record {
    hg_header_t header;
    hg_plant_truth_t truth;
    hg_vision_pose_t pose;
} record_t;

static double now_s(void) {
    struct timespec t;
    clock_gettime(CLOCK_MONOTONIC, &t);
    return (double)t.tv_sec + 1e-9 * (double)t.tv_nsec;
}

static void nap(void) {
    struct timespec t = {0, 5 * 1000 * 1000};
    nanosleep(&t, NULL);
}

/* One whole record into r, waiting out a tail the writer has not finished;
 * 0 on a record, -1 past the deadline. */
static int next(int fd, record_t *r, size_t size, double deadline) {
    size_t got = 0;
    while (got < size) {
        ssize_t n = read(fd, (char *)r + got, size - got);
        if (n > 0) {
            got += (size_t)n;
        } else if (n < 0 && errno != EINTR) {
            perror("spool_tail: read");
            return -1;
        } else if (now_s() > deadline) {
            return -1;
        } else {
            nap();
        }
    }
    return 0;
}

static void print(const char *stream, const record_t *r) {
    if (strcmp(stream, HG_STREAM_TRUTH) == 0) {
        printf("truth,%" PRIu64 ",%.17g,%.17g\n", r->header.tick, r->truth.z, r->truth.v);
    } else {
        printf("pose,%" PRIu64 ",%.17g,%" PRIu64 ",%u\n", r->header.tick, r->pose.y_v,
               r->pose.capture_tick, (unsigned)r->pose.tracking);
    }
}

int main(int argc, char **argv) {
    if (argc < 4 || argc > 5) {
        fprintf(stderr, "usage: spool_tail OUT truth|pose UNTIL_TICK [SECONDS]\n");
        return 2;
    }
    const char *out = argv[1], *stream = argv[2];
    size_t size, checked;
    if (strcmp(stream, HG_STREAM_TRUTH) == 0) {
        size = sizeof(hg_plant_truth_t);
        checked = HG_PLANT_TRUTH_CHECKED_BYTES;
    } else if (strcmp(stream, HG_STREAM_POSE) == 0) {
        size = sizeof(hg_vision_pose_t);
        checked = HG_VISION_POSE_CHECKED_BYTES;
    } else {
        fprintf(stderr, "spool_tail: stream `%s`: truth or pose\n", stream);
        return 2;
    }
    char *end = NULL;
    uint64_t until = strtoull(argv[3], &end, 10);
    if (*argv[3] == '\0' || *end != '\0') {
        fprintf(stderr, "spool_tail: UNTIL_TICK `%s`: not a tick\n", argv[3]);
        return 2;
    }
    double seconds = argc == 5 ? strtod(argv[4], &end) : 60.0;
    if (argc == 5 && (*end != '\0' || !(seconds > 0.0))) {
        fprintf(stderr, "spool_tail: SECONDS `%s`: not a positive number\n", argv[4]);
        return 2;
    }
    char path[4096];
    if (snprintf(path, sizeof path, "%s/spool/%s.bin", out, stream) >= (int)sizeof path) {
        fprintf(stderr, "spool_tail: OUT `%s`: too long\n", out);
        return 2;
    }
    double deadline = now_s() + seconds;
    int fd;
    /* the keeper makes the file once the flight has begun */
    while ((fd = open(path, O_RDONLY)) < 0) {
        if (errno != ENOENT || now_s() > deadline) {
            fprintf(stderr, "spool_tail: %s: %s\n", path, strerror(errno));
            return 1;
        }
        nap();
    }
    record_t r;
    uint64_t refused = 0, newest = 0;
    int reached = 0;
    while (!reached && next(fd, &r, size, deadline) == 0) {
        if (r.header.schema_version != HG_SCHEMA_VERSION || hg_checksum(&r, checked) != r.header.checksum) {
            refused++;
            continue;
        }
        print(stream, &r);
        newest = r.header.tick > newest ? r.header.tick : newest;
        reached = newest >= until;
    }
    close(fd);
    fprintf(stderr, "spool_tail: %s up to tick %" PRIu64 ", %" PRIu64 " refused\n", stream, newest, refused);
    return reached && refused == 0 ? 0 : 1;
}
