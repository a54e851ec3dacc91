/*
 * What the C test programs (run_blob.c, stream_blob.c) share: aligned heap buffers, file I/O, a
 * persistent pthread pool as CtadepthWorkers, workers that break the contract, and the
 * `check NAME STATUS_NAME MESSAGE` lines the Rust tests read.
 */
#ifndef CTADEPTH_TEST_SUPPORT_H
#define CTADEPTH_TEST_SUPPORT_H

#include <pthread.h>
#include <stddef.h>
#include <stdint.h>

#include "ctadepth.h"

/* A heap buffer whose data pointer is aligned (C99 has no aligned_alloc). */
typedef struct {
    void *raw;
    uint8_t *data;
    size_t len;
} Buffer;

int buffer_alloc(Buffer *b, size_t len, size_t align);
int read_file(const char *path, Buffer *b, size_t align);
/* Writes `n` 32-bit values to DIR/NAME little-endian whatever the host's byte order. */
int write_le32(const char *dir, const char *name, const void *values, size_t n);
/* Writes TAG.{inverse_depth,depth,poses}.f32 and TAG.pose_offsets.i32 of a run into DIR. */
int write_outputs(const char *dir, const char *tag, const CtadepthOutput *o);
/* FNV-1a 64 over the little-endian bytes of `n` 32-bit values (tests/fixtures/stream/hashes.txt). */
uint64_t fnv1a_le32(const void *values, size_t n);
void check(const char *name, CtadepthStatus status, const char *message);

/* ---- A persistent pthread pool as CtadepthWorkers: the caller's thread is worker 0, helper
 * thread i is worker i. Parts are claimed under the mutex, so one worker index only ever runs on
 * its own thread and never twice at once. */

#define POOL_MAX 8

typedef struct Pool Pool;

typedef struct {
    Pool *pool;
    size_t worker;
} Helper;

struct Pool {
    pthread_mutex_t lock;
    pthread_cond_t wake; /* helpers: a new job or shutdown */
    pthread_cond_t idle; /* the caller: every part done */
    CtadepthTask task;
    void *task_ctx;
    size_t parts, next, done;
    unsigned long generation;
    int shutdown;
    size_t helpers;
    pthread_t thread[POOL_MAX];
    Helper helper[POOL_MAX];
};

int pool_start(Pool *p, size_t workers);
/* CtadepthWorkers.run with ctx = the Pool. */
void pool_run(void *ctx, size_t parts, CtadepthTask task, void *task_ctx);
void pool_stop(Pool *p);

/* ---- Workers that break the contract, for the error paths. */

/* Returns without running any part. */
void run_nothing(void *ctx, size_t parts, CtadepthTask task, void *task_ctx);
/* Runs every part, all as a worker index past the count. */
void run_bad_worker(void *ctx, size_t parts, CtadepthTask task, void *task_ctx);
/* Runs part 0 twice and never the last part. */
void run_repeat(void *ctx, size_t parts, CtadepthTask task, void *task_ctx);

#endif
