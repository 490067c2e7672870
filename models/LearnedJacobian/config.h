/* LearnedJacobian: configuration, the flat state (ModelInternal) and the derived cache
 * (ModelCache: the path curves, rebuilt from the markers kept in the state, never saved). */
#ifndef CONFIG_H
#define CONFIG_H

#include <stdint.h>
#include "variables.h"

#if MARKER_COUNT < 2
#error "the LearnedJacobian controller needs at least 2 markers (build it with marker_count >= 2)"
#endif

/* Frames in the Jacobian estimator's window at most: twice the largest noisy_window (the noise
 * schedule lengthens the window up to 2 noisy_window). */
#define MAX_WINDOW 2000
#define MAX_SETTING_WINDOW 1000

/* The plain probe estimator whose residuals measure the detection noise (NOISE_WINDOW). */
#define PROBE_WINDOW 8

/* Sample intervals per spline segment (controllers/path.py _SAMPLES_PER_SEGMENT). */
#define SAMPLES_PER_SEGMENT 8
#define MAX_SEGMENTS (MARKER_COUNT - 1)
#define MAX_INTERVALS (SAMPLES_PER_SEGMENT * MAX_SEGMENTS)

/* The bound on the frames a state may have passed (as the camera's frame counter). */
#define MAX_FRAMES 2147483647LL

#define SIDE_LEFT 0
#define SIDE_RIGHT 1

/* One frame of an estimator's window: the tilt step over the typical step and the spot's
 * displacement, or a frame without data (valid = 0). */
typedef struct {
    fmi2Real u[2];                  /* tilt step / tilt_scale (1) */
    fmi2Real dp[2];                 /* spot displacement (px) */
    fmi2Boolean valid;
    fmi2Boolean unused;             /* keeps the struct a multiple of 8 bytes */
} WindowFrame;

/* The sliding-window least-squares estimator (controllers/jacobian.py); its frames live in a
 * ring owned by the image, the oldest at `head`. */
typedef struct {
    fmi2Real seed_weight;           /* frames' worth of data */
    fmi2Real trend_weight;
    int head;                       /* ring index of the oldest frame */
    int count;                      /* frames in the window, <= window */
    int window;                     /* >= 2, <= the ring's capacity */
    fmi2Boolean trend;              /* learn J' */
} Estimator;

/* One camera's state (controllers/learned_jacobian.py _Image). */
typedef struct {
    Estimator estimator;
    Estimator probe;
    WindowFrame ring[MAX_WINDOW];
    WindowFrame probe_ring[PROBE_WINDOW];
    /* detection noise (controllers/spot_filter.py DetectionNoise) */
    fmi2Real lag_product;
    fmi2Real square;
    fmi2Real previous_residual[2];
    /* the spot filter (SpotFilter) */
    fmi2Real position[2];
    fmi2Real variance;
    /* the last detection, the tracker's place on the path, the next frame's Jacobian */
    fmi2Real detection[2];
    fmi2Real sigma;
    fmi2Real jacobian[2][2];
    fmi2Real drift[2];
    fmi2Real gain;
    fmi2Real lateral_gain;
    fmi2Real markers[MARKER_COUNT][2];   /* the markers (px) of the current path curve */
    int noise_count;
    fmi2Boolean has_previous_residual;
    fmi2Boolean has_position;
    fmi2Boolean has_detection;
    fmi2Boolean noisy;
    fmi2Boolean measured;
    fmi2Boolean has_curve;
    fmi2Boolean unused;
} ImageState;

/* Frames the self-calibration keeps (controllers/self_calibration.py, window = 60). */
#define CALIBRATION_WINDOW 60

/* One frame of the self-calibration: tilts, their beam, both spots and the fitted depth. */
typedef struct {
    fmi2Real tilts[2];              /* rad */
    fmi2Real beam[3];               /* unit beam direction in R0 */
    fmi2Real points[2][2];          /* per side: u, v (px); 0 when not seen */
    fmi2Real depth;                 /* m along the beam */
    fmi2Boolean seen[2];
} CalibrationFrame;

/* StereoBeamCalibration: the camera poses refined from the spot's stereo track. */
typedef struct {
    CalibrationFrame frames[CALIBRATION_WINDOW];   /* ring: the oldest at head */
    fmi2Real params[12];            /* per camera: rotation vector (rad), centre shift (m) */
    int head;
    int count;
    fmi2Boolean started;            /* refined once (30 iterations) */
    fmi2Boolean unused;
} SelfCalibration;

/* The values shown on the diagnostic outputs; per side, left then right. */
typedef enum {
    DIAG_SIGMA, DIAG_SIGMA_SIDE, DIAG_DISTANCE = DIAG_SIGMA_SIDE + 2,
    DIAG_ARC = DIAG_DISTANCE + 2, DIAG_NOISE = DIAG_ARC + 2, DIAG_MODEL = DIAG_NOISE + 2,
    DIAG_GAIN = DIAG_MODEL + 2, DIAG_CROSSING = DIAG_GAIN + 2, DIAGNOSTICS = DIAG_CROSSING + 2
} Diagnostic;

/* Event counters (docs/controllers.md), in the order of the outputs. */
typedef enum {
    COUNT_LOST_LEFT, COUNT_LOST_RIGHT, COUNT_DEGENERATE_LEFT, COUNT_DEGENERATE_RIGHT,
    COUNT_SATURATED, COUNT_SKIPPED, COUNT_NOISY, COUNT_COMMANDS, COUNTS
} Counter;

typedef struct {
    ImageState image[2];
    SelfCalibration calibration;
    fmi2Real tilt_step[2];          /* the last command's step (rad) */
    fmi2Real diag[DIAGNOSTICS];
    fmi2Real angles[2];             /* measured tilts at the last frame (rad) */
    fmi2Real command[4];            /* target a, b (rad); velocity a, b (rad/s) */
    fmi2Real last_step_start;       /* the communication point the last doStep started from */
    int64_t frames_passed;          /* frame instants 0 .. frames_passed - 1 are behind */
    int counts[COUNTS];
    fmi2Boolean has_angles;
    fmi2Boolean started;            /* a frame with a path in both images was seen */
    fmi2Boolean finished;           /* the end of the path was reached */
    fmi2Boolean unused;
} ModelInternal;

/* ---- the cache: derived from ModelInternal, rebuilt when it does not match (not state) ---- */

/* The C2 cubic spline through the markers, as controllers/path.py PathCurve (open, degree 3). */
typedef struct {
    int points;                     /* distinct points interpolated (>= 2) */
    int segments;                   /* points - 1 */
    int intervals;                  /* SAMPLES_PER_SEGMENT * segments */
    double size;                    /* bounding-box diagonal of the points */
    double length;                  /* arc length */
    double cusp_speed;
    double breaks[MARKER_COUNT];    /* the knots, 0 .. N - 1 */
    double r[MAX_SEGMENTS][2][4];   /* x, y: descending powers of t = sigma - breaks[seg] */
    double d1[MAX_SEGMENTS][2][3];
    double d2[MAX_SEGMENTS][2][2];
    double d3[MAX_SEGMENTS][2];
    double sx[MAX_INTERVALS + 1], sy[MAX_INTERVALS + 1];    /* samples */
    double dx[MAX_INTERVALS], dy[MAX_INTERVALS], inv_dd[MAX_INTERVALS];  /* chords */
    double sagitta[MAX_INTERVALS];  /* bound of the curve's distance from its chord */
    double ta[MAX_INTERVALS], tb[MAX_INTERVALS];   /* local t of each interval's ends */
    double iv_sigma[MAX_INTERVALS + 1];
    double s_table[MAX_INTERVALS + 1];
} PathCurve;

#define MODEL_CACHE 1
typedef struct {
    PathCurve curves[2][2];         /* per side, two slots: the current and the next curve */
    int current[2];                 /* slot of the curve of ImageState.markers */
    int built[2];                   /* the current slot holds the curve of built_from */
    int built_count[2];
    double built_from[2][MARKER_COUNT][2];
    double observed[2][MARKER_COUNT][2];  /* scratch: this frame's markers (px) */
    double gaps[MAX_INTERVALS + 1]; /* scratch of the closest-point search */
    double bounds[MAX_INTERVALS];
} ModelCache;

#endif /* CONFIG_H */
