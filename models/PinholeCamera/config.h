/* PinholeCamera: configuration and flat internal state. */
#ifndef CONFIG_H
#define CONFIG_H

#include <stdint.h>
#include "variables.h"

/* Largest latency_frames; keep equal to its max in variables.toml (model_validate checks it). */
#define MAX_LATENCY_FRAMES 16

/* The bound on the work of one doStep: at most this many frames (a longer step is refused). */
#define MAX_FRAMES_PER_STEP 1000000

/* Frames kept: the newest and the MAX_LATENCY_FRAMES before it. Frame k sits at k % FRAME_RING. */
#define FRAME_RING (MAX_LATENCY_FRAMES + 1)

/* noise_type values */
#define NOISE_NONE 0
#define NOISE_UNIFORM 1
#define NOISE_GAUSSIAN 2

/* One frame as the camera delivers it. */
typedef struct {
    fmi2Real time;                     /* exposure time t_k (s) */
    fmi2Real spot_u, spot_v;           /* px, noise included; 0 when behind the camera */
    fmi2Boolean spot_in_front;         /* spot_u, spot_v are a projection (else 0) */
    fmi2Boolean spot_visible;
    fmi2Integer markers_in_view;
    fmi2Real marker_u[MARKER_COUNT];   /* px, noise-free */
    fmi2Real marker_v[MARKER_COUNT];
} Measurement;

typedef struct {
    Measurement frames[FRAME_RING];
    int64_t frames_taken;              /* frames 0 .. frames_taken - 1 have been taken */
    uint64_t rng[4];                   /* xoshiro256** state, seeded from noise_seed */
} ModelInternal;

#endif /* CONFIG_H */
