/* The shared helpers of the C test programs (support.h). */
#define _POSIX_C_SOURCE 200809L

#include "support.h"

#include <stdio.h>
#include <stdlib.h>
#include <string.h>

int buffer_alloc(Buffer *b, size_t len, size_t align) {
    b->raw = malloc(len + align);
    if (b->raw == NULL) {
        return 0;
    }
    b->data = (uint8_t *)b->raw + (align - (uintptr_t)b->raw % align) % align;
    b->len = len;
    return 1;
}

int read_file(const char *path, Buffer *b, size_t align) {
    FILE *f = fopen(path, "rb");
    long n;
    if (f == NULL || fseek(f, 0, SEEK_END) != 0 || (n = ftell(f)) < 0 || fseek(f, 0, SEEK_SET) != 0) {
        fprintf(stderr, "cannot read %s\n", path);
        return 0;
    }
    if (!buffer_alloc(b, (size_t)n, align) || fread(b->data, 1, (size_t)n, f) != (size_t)n) {
        fprintf(stderr, "cannot read %s\n", path);
        fclose(f);
        return 0;
    }
    fclose(f);
    return 1;
}

/* The 4 little-endian bytes of value `i` of `values`. */
static void le32(const void *values, size_t i, unsigned char le[4]) {
    uint32_t v;
    memcpy(&v, (const unsigned char *)values + 4 * i, 4);
    le[0] = (unsigned char)v;
    le[1] = (unsigned char)(v >> 8);
    le[2] = (unsigned char)(v >> 16);
    le[3] = (unsigned char)(v >> 24);
}

int write_le32(const char *dir, const char *name, const void *values, size_t n) {
    char path[4096];
    FILE *f;
    size_t i;
    snprintf(path, sizeof path, "%s/%s", dir, name);
    f = fopen(path, "wb");
    if (f == NULL) {
        fprintf(stderr, "cannot write %s\n", path);
        return 0;
    }
    for (i = 0; i < n; i++) {
        unsigned char le[4];
        le32(values, i, le);
        fwrite(le, 1, 4, f);
    }
    return fclose(f) == 0;
}

int write_outputs(const char *dir, const char *tag, const CtadepthOutput *o) {
    char name[256];
    int ok = 1;
    snprintf(name, sizeof name, "%s.inverse_depth.f32", tag);
    ok &= write_le32(dir, name, o->inverse_depth, o->inverse_depth_len);
    snprintf(name, sizeof name, "%s.depth.f32", tag);
    ok &= write_le32(dir, name, o->depth, o->depth_len);
    snprintf(name, sizeof name, "%s.poses.f32", tag);
    ok &= write_le32(dir, name, o->poses, 6 * o->pose_count);
    snprintf(name, sizeof name, "%s.pose_offsets.i32", tag);
    ok &= write_le32(dir, name, o->pose_offsets, o->pose_count);
    return ok;
}

uint64_t fnv1a_le32(const void *values, size_t n) {
    uint64_t h = 0xcbf29ce484222325u;
    size_t i, j;
    for (i = 0; i < n; i++) {
        unsigned char le[4];
        le32(values, i, le);
        for (j = 0; j < 4; j++) {
            h = (h ^ le[j]) * 0x00000100000001b3u;
        }
    }
    return h;
}

void check(const char *name, CtadepthStatus status, const char *message) {
    printf("check %s %s %s\n", name, ctadepth_error_name(status), message);
}

/* Runs parts until none is left; called and returns with the lock held. */
static void pool_parts(Pool *p, size_t worker) {
    while (p->next < p->parts) {
        size_t part = p->next++;
        CtadepthTask task = p->task;
        void *task_ctx = p->task_ctx;
        pthread_mutex_unlock(&p->lock);
        task(task_ctx, part, worker);
        pthread_mutex_lock(&p->lock);
        if (++p->done == p->parts) {
            pthread_cond_broadcast(&p->idle);
        }
    }
}

static void *pool_helper(void *arg) {
    Helper *h = arg;
    Pool *p = h->pool;
    unsigned long seen = 0;
    pthread_mutex_lock(&p->lock);
    for (;;) {
        while (!p->shutdown && p->generation == seen) {
            pthread_cond_wait(&p->wake, &p->lock);
        }
        if (p->shutdown) {
            break;
        }
        seen = p->generation;
        pool_parts(p, h->worker);
    }
    pthread_mutex_unlock(&p->lock);
    return NULL;
}

void pool_run(void *ctx, size_t parts, CtadepthTask task, void *task_ctx) {
    Pool *p = ctx;
    pthread_mutex_lock(&p->lock);
    p->task = task;
    p->task_ctx = task_ctx;
    p->parts = parts;
    p->next = 0;
    p->done = 0;
    p->generation++;
    pthread_cond_broadcast(&p->wake);
    pool_parts(p, 0);
    while (p->done < p->parts) {
        pthread_cond_wait(&p->idle, &p->lock);
    }
    pthread_mutex_unlock(&p->lock);
}

int pool_start(Pool *p, size_t workers) {
    size_t i;
    memset(p, 0, sizeof *p);
    if (workers < 1 || workers > POOL_MAX + 1) {
        return 0;
    }
    pthread_mutex_init(&p->lock, NULL);
    pthread_cond_init(&p->wake, NULL);
    pthread_cond_init(&p->idle, NULL);
    for (i = 0; i + 1 < workers; i++) {
        p->helper[i].pool = p;
        p->helper[i].worker = i + 1;
        if (pthread_create(&p->thread[i], NULL, pool_helper, &p->helper[i]) != 0) {
            return 0;
        }
        p->helpers++;
    }
    return 1;
}

void pool_stop(Pool *p) {
    size_t i;
    pthread_mutex_lock(&p->lock);
    p->shutdown = 1;
    pthread_cond_broadcast(&p->wake);
    pthread_mutex_unlock(&p->lock);
    for (i = 0; i < p->helpers; i++) {
        pthread_join(p->thread[i], NULL);
    }
    pthread_cond_destroy(&p->idle);
    pthread_cond_destroy(&p->wake);
    pthread_mutex_destroy(&p->lock);
}

void run_nothing(void *ctx, size_t parts, CtadepthTask task, void *task_ctx) {
    (void)ctx;
    (void)parts;
    (void)task;
    (void)task_ctx;
}

void run_bad_worker(void *ctx, size_t parts, CtadepthTask task, void *task_ctx) {
    size_t part;
    (void)ctx;
    for (part = 0; part < parts; part++) {
        task(task_ctx, part, 7);
    }
}

void run_repeat(void *ctx, size_t parts, CtadepthTask task, void *task_ctx) {
    size_t part;
    (void)ctx;
    task(task_ctx, 0, 0);
    for (part = 0; part + 1 < parts; part++) {
        task(task_ctx, part, 0);
    }
}
