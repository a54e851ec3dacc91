/*
 * run_blob: the ctadepth C API from C99, as an integrator uses it, and its error paths.
 *
 *   run_blob BLOB FX,FY,CX,CY OUT_DIR OFFSET=FRAME.u8 [OFFSET=FRAME.u8 ...]
 *
 * Parses BLOB, runs it on the frames (raw u8 RGB, height x width x 3) once on the calling thread
 * and once on a 2-thread pthread pool, and writes OUT_DIR/{single,threads}.{inverse_depth,depth,
 * poses}.f32 (raw little-endian f32; poses are pose_count x 6) and .pose_offsets.i32. Before that
 * it drives every error path it can reach and prints one line per check:
 *
 *   check NAME STATUS_NAME MESSAGE
 *
 * The expectations live in the Rust test that runs this program (capi/tests/c_program.rs). Exits
 * non-zero if a successful run fails or the header does not match the library. Built with
 * support.c (buffers, file I/O, the pthread pool, contract-breaking workers).
 */
#define _POSIX_C_SOURCE 200809L

#include <math.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "ctadepth.h"
#include "support.h"

/* ---- The run. */

typedef struct {
    CtadepthModel *model;
    CtadepthFrame frames[CTADEPTH_MAX_FRAMES];
    size_t frame_count;
    float intrinsics[4];
    uint8_t *arena;
    size_t arena_len;
    CtadepthOutput output;
    CtadepthKernels kernels;
    const CtadepthWorkers *workers;
} Run;

static CtadepthStatus run(const Run *r, char *message, size_t message_len) {
    CtadepthOutput out = r->output;
    CtadepthStatus s = ctadepth_run(r->model, r->frames, r->frame_count, r->intrinsics, r->arena, r->arena_len,
                                    &out, r->kernels, r->workers, message, message_len);
    return s;
}

/* Runs `r` (a copy, changed by the caller) and prints the check line. */
static void check_run(const char *name, const Run *r) {
    char message[512];
    CtadepthStatus s = run(r, message, sizeof message);
    check(name, s, message);
}

static void check_parse(const char *name, const uint8_t *blob, size_t len, CtadepthModel *model) {
    char message[512];
    CtadepthStatus s = ctadepth_model_parse(blob, len, model, message, sizeof message);
    check(name, s, message);
}

/* The error paths of the model queries and of parsing (the blob is restored afterwards). */
static void check_model_errors(Buffer *blob, CtadepthModel *model) {
    static CtadepthModel empty; /* zero: never parsed */
    size_t a = 0, b = 0, count = 0;
    int32_t one[1];
    uint8_t saved;
    char cut[8];

    check_parse("parse_null_blob", NULL, blob->len, model);
    check_parse("parse_null_model", blob->data, blob->len, NULL);
    check_parse("parse_truncated", blob->data, blob->len - 1, model);
    check_parse("parse_empty", blob->data, 0, model);
    check_parse("parse_misaligned", blob->data + 1, blob->len - 1, model);
    saved = blob->data[blob->len / 2];
    blob->data[blob->len / 2] ^= 0x01;
    check_parse("parse_corrupt", blob->data, blob->len, model);
    blob->data[blob->len / 2] = saved;
    saved = blob->data[8]; /* the low byte of the format version */
    blob->data[8] = 99;
    check_parse("parse_version", blob->data, blob->len, model);
    blob->data[8] = saved;
    /* The message is cut to the buffer and stays NUL-terminated. */
    ctadepth_model_parse(blob->data, blob->len - 1, model, cut, sizeof cut);
    printf("check message_cut %s %zu\n", strlen(cut) < sizeof cut ? "CTADEPTH_OK" : "overflow", strlen(cut));

    check("query_unparsed", ctadepth_model_arena(&empty, &a, &b), "");
    check("query_after_failed_parse", ctadepth_model_arena(model, &a, &b), "");
    check("query_null_model", ctadepth_model_arena(NULL, &a, &b), "");
    check_parse("parse", blob->data, blob->len, model);
    check("query_null_out", ctadepth_model_arena(model, NULL, &b), "");
    check("query_small_buffer", ctadepth_model_frame_offsets(model, one, 1, &count), "");
    printf("check query_small_buffer_count %s %zu\n", count == 4 ? "CTADEPTH_OK" : "wrong", count);
    check("query_count_only", ctadepth_model_frame_offsets(model, NULL, 0, &count), "");
}

/* The error paths of a run: each starts from the good run `good` and changes one thing. */
static void check_run_errors(const Run *good, Buffer *arena_buf, float *spare) {
    static CtadepthModel empty;
    Run r;
    CtadepthWorkers w;
    size_t max_workers = 0;
    ctadepth_model_max_workers(good->model, &max_workers);

    r = *good; r.model = NULL; check_run("run_null_model", &r);
    r = *good; r.model = &empty; check_run("run_unparsed", &r);
    r = *good; r.frames[1].rgb = NULL; check_run("run_null_frame", &r);
    r = *good; r.arena = NULL; check_run("run_null_arena", &r);
    r = *good; r.output.depth = NULL; check_run("run_null_output", &r);
    r = *good; r.arena_len -= 1; check_run("arena_small", &r);
    r = *good; r.arena = arena_buf->data + 1; check_run("arena_misaligned", &r);
    r = *good; r.frame_count -= 1; check_run("frames_missing", &r);
    r = *good; r.frames[1].offset = r.frames[0].offset; check_run("frames_duplicate", &r);
    r = *good; r.frames[0].offset = 1000; check_run("frames_unknown", &r);
    r = *good; r.frame_count = CTADEPTH_MAX_FRAMES + 1; check_run("frames_too_many", &r);
    r = *good; r.frames[2].len -= 1; check_run("frame_size", &r);
    /* Overlap is checked before sizes: a frame inside the arena is OVERLAP, whatever its length. */
    r = *good; r.frames[2].rgb = r.arena; r.frames[2].len -= 1; check_run("frame_size_in_arena", &r);
    r = *good; r.output.inverse_depth_len -= 1; check_run("output_size", &r);
    r = *good; r.output.depth = (float *)(void *)((uint8_t *)spare + 1); check_run("output_misaligned", &r);
    r = *good; r.output.depth = r.output.inverse_depth; check_run("overlap_outputs", &r);
    r = *good; r.arena = (uint8_t *)r.output.depth; r.arena_len = 64; check_run("overlap_arena_output", &r);
    r = *good; r.intrinsics[0] = 0.0f; check_run("intrinsics_zero_focal", &r);
    r = *good; r.intrinsics[2] = (float)NAN; check_run("intrinsics_nan", &r);
    r = *good; r.kernels = 99; check_run("kernel_choice", &r);
#if defined(__x86_64__) || defined(_M_X64)
    r = *good; r.kernels = CTADEPTH_KERNELS_NEON; check_run("kernel_unavailable", &r);
#else
    r = *good; r.kernels = CTADEPTH_KERNELS_AVX2; check_run("kernel_unavailable", &r);
#endif
    w.ctx = NULL;
    w.run = run_nothing;
    w.count = 0; r = *good; r.workers = &w; check_run("workers_zero", &r);
    w.count = max_workers + 1; r = *good; r.workers = &w; check_run("workers_too_many", &r);
    w.count = 2; w.run = NULL; r = *good; r.workers = &w; check_run("workers_no_run", &r);
    w.run = run_nothing; r = *good; r.workers = &w; check_run("workers_skip", &r);
    w.run = run_bad_worker; r = *good; r.workers = &w; check_run("workers_bad_index", &r);
    w.run = run_repeat; r = *good; r.workers = &w; check_run("workers_repeat", &r);
    {
        /* A failed run leaves no poses behind. */
        CtadepthOutput out = good->output;
        out.pose_count = 5;
        ctadepth_run(good->model, good->frames, good->frame_count, good->intrinsics, good->arena, 1, &out,
                     good->kernels, NULL, NULL, 0);
        printf("check failed_run_pose_count %s %zu\n", out.pose_count == 0 ? "CTADEPTH_OK" : "stale", out.pose_count);
    }
}

int main(int argc, char **argv) {
    static CtadepthModel model;
    Buffer blob, arena_buf, frame_buf[CTADEPTH_MAX_FRAMES];
    Run good;
    size_t arena_bytes = 0, arena_align = 0, h = 0, w = 0, i, pose_count = 0;
    float *inv, *depth, *spare;
    char message[512];
    CtadepthStatus s;
    CtadepthWorkers workers;
    Pool pool;
    const char *out_dir;

    if (argc < 5) {
        fprintf(stderr, "usage: %s BLOB FX,FY,CX,CY OUT_DIR OFFSET=FRAME.u8...\n", argv[0]);
        return 2;
    }
    if (ctadepth_abi_version() != CTADEPTH_ABI_VERSION) {
        fprintf(stderr, "header ABI %d, library ABI %u\n", CTADEPTH_ABI_VERSION, (unsigned)ctadepth_abi_version());
        return 1;
    }
    memset(&good, 0, sizeof good);
    if (sscanf(argv[2], "%f,%f,%f,%f", &good.intrinsics[0], &good.intrinsics[1], &good.intrinsics[2],
               &good.intrinsics[3]) != 4) {
        fprintf(stderr, "bad intrinsics %s\n", argv[2]);
        return 2;
    }
    out_dir = argv[3];
    if (!read_file(argv[1], &blob, CTADEPTH_BLOB_ALIGN)) {
        return 1;
    }
    s = ctadepth_model_parse(blob.data, blob.len, &model, message, sizeof message);
    if (s != CTADEPTH_OK) {
        fprintf(stderr, "parse: %s: %s\n", ctadepth_error_name(s), message);
        return 1;
    }
    ctadepth_model_arena(&model, &arena_bytes, &arena_align);
    ctadepth_model_input_size(&model, &h, &w);
    ctadepth_model_pose_count(&model, &pose_count);
    printf("model arena %zu align %zu input %zux%zu poses %zu\n", arena_bytes, arena_align, h, w, pose_count);

    good.model = &model;
    good.frame_count = (size_t)(argc - 4);
    if (good.frame_count > CTADEPTH_MAX_FRAMES) {
        fprintf(stderr, "too many frames\n");
        return 2;
    }
    for (i = 0; i < good.frame_count; i++) {
        char *eq = strchr(argv[4 + i], '=');
        if (eq == NULL) {
            fprintf(stderr, "frame %s is not OFFSET=PATH\n", argv[4 + i]);
            return 2;
        }
        *eq = '\0';
        good.frames[i].offset = (int32_t)strtol(argv[4 + i], NULL, 10);
        if (!read_file(eq + 1, &frame_buf[i], 1)) {
            return 1;
        }
        good.frames[i].rgb = frame_buf[i].data;
        good.frames[i].len = frame_buf[i].len;
    }
    /* One spare byte past the arena, for the misaligned-arena check. */
    if (!buffer_alloc(&arena_buf, arena_bytes + 1, arena_align)) {
        return 1;
    }
    good.arena = arena_buf.data;
    good.arena_len = arena_bytes;
    inv = malloc(h * w * sizeof *inv);
    depth = malloc(h * w * sizeof *depth);
    spare = malloc((h * w + 1) * sizeof *spare);
    if (inv == NULL || depth == NULL || spare == NULL) {
        return 1;
    }
    good.output.inverse_depth = inv;
    good.output.inverse_depth_len = h * w;
    good.output.depth = depth;
    good.output.depth_len = h * w;
    good.kernels = CTADEPTH_KERNELS_AUTO;
    good.workers = NULL;

    check_model_errors(&blob, &model);
    check_run_errors(&good, &arena_buf, spare);

    s = ctadepth_run(&model, good.frames, good.frame_count, good.intrinsics, good.arena, good.arena_len,
                     &good.output, good.kernels, NULL, message, sizeof message);
    printf("run single %s %s\n", ctadepth_error_name(s), message);
    if (s != CTADEPTH_OK || !write_outputs(out_dir, "single", &good.output)) {
        return 1;
    }

    if (!pool_start(&pool, 2)) {
        fprintf(stderr, "cannot start the pool\n");
        return 1;
    }
    workers.count = 2;
    workers.ctx = &pool;
    workers.run = pool_run;
    memset(inv, 0, h * w * sizeof *inv);
    memset(depth, 0, h * w * sizeof *depth);
    s = ctadepth_run(&model, good.frames, good.frame_count, good.intrinsics, good.arena, good.arena_len,
                     &good.output, good.kernels, &workers, message, sizeof message);
    pool_stop(&pool);
    printf("run threads %s %s\n", ctadepth_error_name(s), message);
    if (s != CTADEPTH_OK || !write_outputs(out_dir, "threads", &good.output)) {
        return 1;
    }

    for (i = 0; i < good.frame_count; i++) {
        free(frame_buf[i].raw);
    }
    free(spare);
    free(depth);
    free(inv);
    free(arena_buf.raw);
    free(blob.raw);
    return 0;
}
