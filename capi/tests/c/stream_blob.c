/*
 * stream_blob: a camera stream through the ctadepth C API from C99, as an ECU's camera loop runs
 * it, and the error paths of the streaming calls.
 *
 *   stream_blob BLOB NO_PLAN_BLOB FX,FY,CX,CY FRAMES.u8 OUT_DIR
 *
 * FRAMES.u8 holds camera frames (u8 RGB, height x width x 3) one after the other; NO_PLAN_BLOB is
 * a blob without a stream plan. The camera is streamed three times, each on a fresh stream:
 * - single:  calling thread, every reference run as soon as it is ready;
 * - threads: a 2-thread pthread pool, every reference run as soon as it is ready;
 * - late:    the pool, with the odd references missing their deadline (skipped, while every
 *            frame is still encoded).
 * Each reference run writes OUT_DIR/MODE.REFERENCE.{inverse_depth,depth,poses}.f32 and
 * .pose_offsets.i32 (raw little endian) and prints
 *
 *   stream MODE reference R inverse_depth HEX depth HEX poses HEX
 *
 * (FNV-1a 64, as tests/fixtures/stream/hashes.txt). The error paths print one line each:
 *
 *   check NAME STATUS_NAME MESSAGE
 *
 * The expectations live in capi/tests/c_program.rs. Exits non-zero if a call that should succeed
 * fails. Built with support.c.
 */
#define _POSIX_C_SOURCE 200809L

#include <inttypes.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "ctadepth.h"
#include "support.h"

/* What every call of a stream shares. */
typedef struct {
    const CtadepthModel *model;
    uint8_t *arena;
    size_t arena_len;
    const uint8_t *camera; /* frame i at camera + i * frame_len */
    size_t frames, frame_len;
    float intrinsics[4];
    CtadepthOutput output;
    uint64_t lag; /* ctadepth_stream_lag: frames between a reference and the newest it reads */
} Ctx;

static CtadepthStatus encode(const Ctx *c, CtadepthStream *stream, size_t frame, const CtadepthWorkers *workers,
                             uint64_t *sequence, char *message, size_t message_len) {
    return ctadepth_stream_encode(c->model, stream, c->arena, c->arena_len, c->camera + frame * c->frame_len,
                                  c->frame_len, CTADEPTH_KERNELS_AUTO, workers, sequence, message, message_len);
}

static CtadepthStatus run_reference(const Ctx *c, const CtadepthStream *stream, uint64_t reference,
                                    const CtadepthWorkers *workers, CtadepthOutput *out, char *message,
                                    size_t message_len) {
    *out = c->output;
    return ctadepth_stream_run_reference(c->model, stream, c->arena, c->arena_len, reference, c->intrinsics, out,
                                         CTADEPTH_KERNELS_AUTO, workers, message, message_len);
}

/* The check line of a reference run on `stream`. */
static void check_reference(const char *name, const Ctx *c, const CtadepthStream *stream, uint64_t reference) {
    char message[512];
    CtadepthOutput out;
    check(name, run_reference(c, stream, reference, NULL, &out, message, sizeof message), message);
}

/* The camera loop: encode every frame; run the newest ready reference unless it is late. */
static int stream_camera(const char *mode, const Ctx *c, const CtadepthWorkers *workers, int odd_are_late,
                         const char *out_dir) {
    static CtadepthStream stream;
    char message[512], tag[64];
    size_t i;
    CtadepthStatus s = ctadepth_stream_init(c->model, &stream);
    if (s != CTADEPTH_OK) {
        fprintf(stderr, "%s: init: %s\n", mode, ctadepth_error_name(s));
        return 0;
    }
    int started = 0;
    uint64_t first = 0;
    for (i = 0; i < c->frames; i++) {
        uint64_t sequence = 0, reference = 0;
        uint8_t ready = 0;
        CtadepthOutput out;
        s = encode(c, &stream, i, workers, &sequence, message, sizeof message);
        if (s != CTADEPTH_OK || sequence != i) {
            fprintf(stderr, "%s: encode %zu: %s: %s\n", mode, i, ctadepth_error_name(s), message);
            return 0;
        }
        ctadepth_stream_ready_reference(&stream, &ready, &reference);
        if (!ready) {
            continue;
        }
        if (!started && strcmp(mode, "single") == 0) {
            /* The stream start: the first reference and how many frames it took (the rule of
             * ctadepth_stream_ready_reference; c_program.rs derives it from the offsets). */
            printf("check stream_start CTADEPTH_OK frames %zu reference %" PRIu64 "\n", i + 1, reference);
        }
        if (!started) {
            first = reference;
        }
        started = 1;
        if (odd_are_late && reference % 2 == 1) {
            /* Its deadline has passed: drop it; the next frame's encode still runs. */
            printf("skip %s reference %" PRIu64 "\n", mode, reference);
            continue;
        }
        s = run_reference(c, &stream, reference, workers, &out, message, sizeof message);
        if (s != CTADEPTH_OK) {
            fprintf(stderr, "%s: reference %" PRIu64 ": %s: %s\n", mode, reference, ctadepth_error_name(s), message);
            return 0;
        }
        snprintf(tag, sizeof tag, "%s.%" PRIu64, mode, reference);
        if (!write_outputs(out_dir, tag, &out)) {
            return 0;
        }
        printf("stream %s reference %" PRIu64 " inverse_depth %016" PRIx64 " depth %016" PRIx64 " poses %016" PRIx64
               "\n",
               mode, reference, fnv1a_le32(out.inverse_depth, out.inverse_depth_len),
               fnv1a_le32(out.depth, out.depth_len), fnv1a_le32(out.poses, 6 * out.pose_count));
    }
    /* Once the ring has moved on, the first reference's oldest frame is gone. */
    if (strcmp(mode, "single") == 0) {
        check_reference("run_evicted", c, &stream, first);
    } else if (odd_are_late) {
        check_reference("late_reference_evicted", c, &stream, 3);
    }
    return 1;
}

static void check_value(const char *name, CtadepthStatus s, uint64_t value) {
    printf("check %s %s %" PRIu64 "\n", name, ctadepth_error_name(s), value);
}

/* The error paths of the streaming calls on their own stream (leaves the arena scratch). */
static int check_stream_errors(const Ctx *c, const CtadepthModel *no_plan, uint8_t *other_arena) {
    static CtadepthModel empty;                /* zero: never parsed */
    static CtadepthStream stream, uninit, raw[2];
    CtadepthStream *misaligned = (CtadepthStream *)(void *)((uint8_t *)&raw[0] + 8);
    CtadepthStream *inside = (CtadepthStream *)(void *)c->arena;
    char message[512];
    uint64_t value = 0, reference = 0;
    uint8_t ready = 9;
    size_t bytes = 99, i;
    CtadepthWorkers broken = {2, NULL, run_nothing};
    CtadepthOutput out;
    Ctx bad;
    CtadepthStatus s;

    s = ctadepth_model_cache_bytes(c->model, &bytes);
    check_value("cache_bytes", s, bytes);
    s = ctadepth_model_cache_bytes(no_plan, &bytes);
    check_value("cache_bytes_no_plan", s, bytes);
    check("init_no_plan", ctadepth_stream_init(no_plan, &stream), "");
    check("init_null_model", ctadepth_stream_init(NULL, &stream), "");
    check("init_unparsed", ctadepth_stream_init(&empty, &stream), "");
    check("init_null_stream", ctadepth_stream_init(c->model, NULL), "");
    check("init_misaligned", ctadepth_stream_init(c->model, misaligned), "");
    /* A failed init leaves no stream, even where one was. */
    ctadepth_stream_init(c->model, &stream);
    ctadepth_stream_init(no_plan, &stream);
    check("ready_after_failed_init", ctadepth_stream_ready_reference(&stream, &ready, &reference), "");
    s = encode(c, &uninit, 0, NULL, NULL, message, sizeof message);
    check("encode_uninit", s, message);
    check("ready_uninit", ctadepth_stream_ready_reference(&uninit, &ready, &reference), "");

    if (ctadepth_stream_init(c->model, &stream) != CTADEPTH_OK) {
        return 0;
    }
    s = ctadepth_stream_ready_reference(&stream, &ready, &reference);
    check_value("ready_empty", s, ready);
    check("ready_null_out", ctadepth_stream_ready_reference(&stream, NULL, &reference), "");
    s = ctadepth_stream_lag(&stream, &value);
    check_value("lag", s, value);

    s = ctadepth_stream_encode(c->model, &stream, c->arena, c->arena_len, NULL, c->frame_len, CTADEPTH_KERNELS_AUTO,
                               NULL, NULL, message, sizeof message);
    check("encode_null_rgb", s, message);
    s = ctadepth_stream_encode(c->model, NULL, c->arena, c->arena_len, c->camera, c->frame_len,
                               CTADEPTH_KERNELS_AUTO, NULL, NULL, message, sizeof message);
    check("encode_null_stream", s, message);
    bad = *c;
    bad.frame_len -= 1;
    s = encode(&bad, &stream, 0, NULL, NULL, message, sizeof message);
    check("encode_frame_size", s, message);
    bad = *c;
    bad.arena_len -= 1;
    s = encode(&bad, &stream, 0, NULL, NULL, message, sizeof message);
    check("encode_arena_small", s, message);
    bad = *c;
    bad.arena = c->arena + 1; /* the buffer has room for it */
    s = encode(&bad, &stream, 0, NULL, NULL, message, sizeof message);
    check("encode_arena_misaligned", s, message);
    bad = *c;
    bad.camera = c->arena;
    s = encode(&bad, &stream, 0, NULL, NULL, message, sizeof message);
    check("encode_overlap_rgb_arena", s, message);
    if (ctadepth_stream_init(c->model, inside) != CTADEPTH_OK) {
        return 0;
    }
    s = encode(c, inside, 0, NULL, NULL, message, sizeof message);
    check("encode_overlap_stream_arena", s, message);
    bad = *c;
    bad.model = no_plan;
    s = encode(&bad, &stream, 0, NULL, NULL, message, sizeof message);
    check("encode_other_model", s, message);
    s = ctadepth_stream_next_frame(&stream, &value);
    check_value("refused_frames_not_counted", s, value);

    for (i = 0; i < 3; i++) {
        if (encode(c, &stream, i, NULL, NULL, message, sizeof message) != CTADEPTH_OK) {
            fprintf(stderr, "encode %zu: %s\n", i, message);
            return 0;
        }
    }
    /* Three frames: fewer than the blob's span of four, so nothing is ready, and reference 3's
     * own frame is the first one missing. */
    s = ctadepth_stream_ready_reference(&stream, &ready, &reference);
    check_value("ready_before_start", s, ready);
    check_reference("run_not_yet_encoded", c, &stream, 3);
    check_reference("run_before_first_frame", c, &stream, 0);
    bad = *c;
    bad.arena = other_arena;
    s = encode(&bad, &stream, 3, NULL, NULL, message, sizeof message);
    check("encode_other_arena", s, message);
    s = run_reference(&bad, &stream, 1, NULL, &out, message, sizeof message);
    check("run_other_arena", s, message);

    /* Workers that break the contract: the frame takes its number but is not cached. */
    s = encode(c, &stream, 3, &broken, &value, message, sizeof message);
    check("encode_workers_broken", s, message);
    check_value("broken_frame_sequence", CTADEPTH_OK, value);
    s = ctadepth_stream_ready_reference(&stream, &ready, &reference);
    check_value("ready_after_broken", s, ready ? reference : UINT64_MAX);
    /* The reference whose newest frame is 3 (3 - lag) needs it. */
    check_reference("run_needs_broken_frame", c, &stream, 3 - c->lag);
    /* Frames 4 to 7 (the camera again from its start): the reference whose newest frame is 7
     * (7 - lag) reads frames 4 to 7 (the blob spans four frames) and no longer needs frame 3. */
    for (i = 4; i < 8; i++) {
        if (encode(c, &stream, i % c->frames, NULL, NULL, message, sizeof message) != CTADEPTH_OK) {
            fprintf(stderr, "encode %zu: %s\n", i, message);
            return 0;
        }
    }
    check_reference("run_after_broken", c, &stream, 7 - c->lag);

    bad = *c;
    bad.output.depth = NULL;
    s = run_reference(&bad, &stream, 7 - c->lag, NULL, &out, message, sizeof message);
    check("run_null_output", s, message);
    bad = *c;
    bad.intrinsics[0] = 0.0f;
    s = run_reference(&bad, &stream, 7 - c->lag, NULL, &out, message, sizeof message);
    check("run_bad_intrinsics", s, message);
    bad = *c;
    bad.arena_len -= 1;
    s = run_reference(&bad, &stream, 7 - c->lag, NULL, &out, message, sizeof message);
    check("run_arena_small", s, message);
    s = run_reference(c, &uninit, 7 - c->lag, NULL, &out, message, sizeof message);
    check("run_uninit", s, message);
    s = run_reference(c, &stream, 7 - c->lag, &broken, &out, message, sizeof message);
    check("run_workers_broken", s, message);
    check_value("failed_run_pose_count", CTADEPTH_OK, out.pose_count);
    /* A failed run reads the cache only: the reference still runs afterwards. */
    check_reference("run_after_failed_run", c, &stream, 7 - c->lag);
    return 1;
}

int main(int argc, char **argv) {
    static CtadepthModel model, no_plan;
    Buffer blob, no_plan_blob, camera, arena_buf, other_arena;
    size_t arena_bytes = 0, arena_align = 0, h = 0, w = 0;
    char message[512];
    CtadepthStatus s;
    CtadepthWorkers workers;
    Pool pool;
    Ctx c;
    float *inv, *depth;
    int ok;

    if (argc != 6) {
        fprintf(stderr, "usage: %s BLOB NO_PLAN_BLOB FX,FY,CX,CY FRAMES.u8 OUT_DIR\n", argv[0]);
        return 2;
    }
    if (ctadepth_abi_version() != CTADEPTH_ABI_VERSION) {
        fprintf(stderr, "header ABI %d, library ABI %u\n", CTADEPTH_ABI_VERSION, (unsigned)ctadepth_abi_version());
        return 1;
    }
    memset(&c, 0, sizeof c);
    if (sscanf(argv[3], "%f,%f,%f,%f", &c.intrinsics[0], &c.intrinsics[1], &c.intrinsics[2], &c.intrinsics[3]) !=
        4) {
        fprintf(stderr, "bad intrinsics %s\n", argv[3]);
        return 2;
    }
    if (!read_file(argv[1], &blob, CTADEPTH_BLOB_ALIGN) || !read_file(argv[2], &no_plan_blob, CTADEPTH_BLOB_ALIGN) ||
        !read_file(argv[4], &camera, 1)) {
        return 1;
    }
    s = ctadepth_model_parse(blob.data, blob.len, &model, message, sizeof message);
    if (s == CTADEPTH_OK) {
        s = ctadepth_model_parse(no_plan_blob.data, no_plan_blob.len, &no_plan, message, sizeof message);
    }
    if (s != CTADEPTH_OK) {
        fprintf(stderr, "parse: %s: %s\n", ctadepth_error_name(s), message);
        return 1;
    }
    ctadepth_model_arena(&model, &arena_bytes, &arena_align);
    ctadepth_model_input_size(&model, &h, &w);
    c.model = &model;
    c.frame_len = h * w * 3;
    c.camera = camera.data;
    c.frames = camera.len / c.frame_len;
    if (c.frames * c.frame_len != camera.len || c.frames < 4) {
        fprintf(stderr, "%s: %zu bytes is not whole %zux%zu frames (at least 4)\n", argv[4], camera.len, h, w);
        return 2;
    }
    if (!buffer_alloc(&arena_buf, arena_bytes, arena_align) || !buffer_alloc(&other_arena, arena_bytes, arena_align)) {
        return 1;
    }
    c.arena = arena_buf.data;
    c.arena_len = arena_bytes;
    inv = malloc(h * w * sizeof *inv);
    depth = malloc(h * w * sizeof *depth);
    if (inv == NULL || depth == NULL) {
        return 1;
    }
    c.output.inverse_depth = inv;
    c.output.inverse_depth_len = h * w;
    c.output.depth = depth;
    c.output.depth_len = h * w;
    printf("stream frames %zu of %zux%zu\n", c.frames, h, w);
    {
        static CtadepthStream probe;
        if (ctadepth_stream_init(&model, &probe) != CTADEPTH_OK || ctadepth_stream_lag(&probe, &c.lag) != CTADEPTH_OK) {
            fprintf(stderr, "cannot read the stream's lag\n");
            return 1;
        }
    }

    if (!check_stream_errors(&c, &no_plan, other_arena.data)) {
        return 1;
    }
    if (!pool_start(&pool, 2)) {
        fprintf(stderr, "cannot start the pool\n");
        return 1;
    }
    workers.count = 2;
    workers.ctx = &pool;
    workers.run = pool_run;
    ok = stream_camera("single", &c, NULL, 0, argv[5]) && stream_camera("threads", &c, &workers, 0, argv[5]) &&
         stream_camera("late", &c, &workers, 1, argv[5]);
    pool_stop(&pool);

    free(depth);
    free(inv);
    free(other_arena.raw);
    free(arena_buf.raw);
    free(camera.raw);
    free(no_plan_blob.raw);
    free(blob.raw);
    return ok ? 0 : 1;
}
