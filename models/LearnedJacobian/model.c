/* LearnedJacobian: the learned-Jacobian path-following controller as an FMU. At the first
 * communication point at or after each camera frame instant, one command from the inputs as set
 * then (sample and hold); the law itself is law.c. Timing, equations, limits: README.md. */
#include <limits.h>
#include <stdio.h>
#include <string.h>
#include "fmu_instance.h"
#include "law.h"
#include "path_curve.h"

/* A frame instant up to this fraction of a frame period after a communication point still
 * belongs to it (as the camera's FRAME_TIME_TOLERANCE): a master stepping a whole number of
 * steps per frame computes at the frame instants despite rounding. */
#define FRAME_TIME_TOLERANCE 1e-9

static const char *const SIDE_NAMES[2] = {"left", "right"};

/* Time of frame instant k, from the counter (never accumulated). */
static double frame_instant(const ModelInstance *inst, int64_t k) {
    return inst->d.start_time + (double)k / inst->d.v.frame_rate;
}

/* The number of frame instants at or before t (within the tolerance), so frames 0 .. count - 1;
 * MAX_FRAMES + 1 past the frame bound, -1 when the time's resolution cannot tell frames apart
 * (a start time so large that start + k / frame_rate no longer grows with k). */
static int64_t frames_until(const ModelInstance *inst, double t) {
    double limit = t + FRAME_TIME_TOLERANCE / inst->d.v.frame_rate;
    double estimate = floor((limit - inst->d.start_time) * inst->d.v.frame_rate);
    if (!(estimate >= 0.0)) estimate = 0.0;
    if (estimate > (double)MAX_FRAMES) return MAX_FRAMES + 1;
    int64_t k = (int64_t)estimate;
    /* the estimate is off by rounding only: settle it on frame_instant itself, a few steps */
    for (int n = 0; k > 0 && frame_instant(inst, k - 1) > limit; n++, k--)
        if (n >= 4) return -1;
    for (int n = 0; k <= MAX_FRAMES && frame_instant(inst, k) <= limit; n++, k++)
        if (n >= 4) return -1;
    return k;
}

/* ---- hooks ---- */

fmi2Status model_validate(ModelInstance *inst) {
    char reason[256];
    if (law_check_parameters(&inst->d.v, reason, sizeof(reason)) != 0) {
        log_error(inst, "%s", reason);
        return fmi2Error;
    }
    return fmi2OK;
}

void model_initialize(ModelInstance *inst) {
    law_reset(&inst->d.v, &inst->d.s);
    inst->d.s.last_step_start = inst->d.start_time;
    inst->cache.built[0] = inst->cache.built[1] = 0;
}

fmi2Real model_max_internal_step(const ModelInstance *inst) {
    (void)inst;
    return 0.0;  /* frames come from the counter: one sub-step per doStep */
}

/* The observation of the inputs as set; markers into the cache's scratch. */
static void observe(ModelInstance *inst, Observation *obs) {
    const Variables *v = &inst->d.v;
    int n = (int)v->marker_count;
    double (*left)[2] = inst->cache.observed[SIDE_LEFT], (*right)[2] = inst->cache.observed[SIDE_RIGHT];
    for (int i = 0; i < n; i++) {
        left[i][0] = v->left_marker_u[i];
        left[i][1] = v->left_marker_v[i];
        right[i][0] = v->right_marker_u[i];
        right[i][1] = v->right_marker_v[i];
    }
    obs->spot[SIDE_LEFT][0] = v->left_spot_u;
    obs->spot[SIDE_LEFT][1] = v->left_spot_v;
    obs->spot[SIDE_RIGHT][0] = v->right_spot_u;
    obs->spot[SIDE_RIGHT][1] = v->right_spot_v;
    obs->visible[SIDE_LEFT] = v->left_spot_visible != fmi2False;
    obs->visible[SIDE_RIGHT] = v->right_spot_visible != fmi2False;
    obs->markers[SIDE_LEFT] = (const double (*)[2])left;
    obs->markers[SIDE_RIGHT] = (const double (*)[2])right;
    obs->marker_count = n;
    obs->angles[0] = v->angle_a;
    obs->angles[1] = v->angle_b;
}

/* At a doStep from t: if frame instants have passed since the last command (t_k <= t), one
 * command from the inputs as set now. Frames before the first whose markers make a path in both
 * images are skipped (an importer that starts every connection at 0, as FMPy's SSP runner). */
fmi2Status model_step(ModelInstance *inst, fmi2Real t_end) {
    ModelInternal *s = &inst->d.s;
    double t = inst->d.time;
    (void)t_end;
    s->last_step_start = t;
    int64_t due = frames_until(inst, t);
    if (due < 0) {
        log_error(inst, "fmi2DoStep: at t = %.16g s (start time %.16g s) the time's resolution "
                        "cannot tell frames of frame_rate = %.16g Hz apart; use a start time "
                        "nearer 0", t, inst->d.start_time, inst->d.v.frame_rate);
        return fmi2Error;
    }
    if (due > MAX_FRAMES) {
        log_error(inst, "fmi2DoStep: the frame count would pass %lld at t = %.16g s at "
                        "frame_rate = %.16g Hz; use a lower frame_rate or a shorter experiment",
                  MAX_FRAMES, t, inst->d.v.frame_rate);
        return fmi2Error;
    }
    if (due <= s->frames_passed) return fmi2OK;
    int64_t frame = due - 1;
    s->frames_passed = due;
    if (s->finished) return fmi2OK;
    Observation obs;
    observe(inst, &obs);
    if (!s->started) {
        for (int side = 0; side < 2; side++)
            if (curve_distinct_points(obs.markers[side], obs.marker_count) < 2) {
                s->counts[COUNT_SKIPPED]++;
                log_event(inst, "frame %lld at t = %.16g s skipped: the %s image's markers make "
                                "no path yet (fewer than 2 distinct points)", (long long)frame, t,
                          SIDE_NAMES[side]);
                return fmi2OK;
            }
        s->started = fmi2True;
        log_event(inst, "started at frame %lld, t = %.16g s", (long long)frame, t);
    }
    char reason[256];
    if (law_frame(&inst->d.v, s, &inst->cache, &obs, reason, sizeof(reason)) != 0) {
        log_error(inst, "fmi2DoStep: frame %lld at t = %.16g s: %s", (long long)frame, t,
                  reason);
        return fmi2Error;
    }
    if (s->finished)
        log_event(inst, "end of the path at frame %lld, t = %.16g s (sigma = %.16g)",
                  (long long)frame, t, s->diag[DIAG_SIGMA]);
    return fmi2OK;
}

void model_calculate_outputs(ModelInstance *inst) {
    Variables *v = &inst->d.v;
    const ModelInternal *s = &inst->d.s;
    v->target_a = s->command[0];
    v->target_b = s->command[1];
    v->velocity_a = s->command[2];
    v->velocity_b = s->command[3];
    v->finished = s->finished;
    v->frame_count = s->counts[COUNT_COMMANDS];
    v->sigma = s->diag[DIAG_SIGMA];
    v->sigma_left = s->diag[DIAG_SIGMA_SIDE];
    v->sigma_right = s->diag[DIAG_SIGMA_SIDE + 1];
    v->distance_left = s->diag[DIAG_DISTANCE];
    v->distance_right = s->diag[DIAG_DISTANCE + 1];
    v->arc_left = s->diag[DIAG_ARC];
    v->arc_right = s->diag[DIAG_ARC + 1];
    v->noise_left = s->diag[DIAG_NOISE];
    v->noise_right = s->diag[DIAG_NOISE + 1];
    v->model_left = s->diag[DIAG_MODEL];
    v->model_right = s->diag[DIAG_MODEL + 1];
    v->gain_left = s->diag[DIAG_GAIN];
    v->gain_right = s->diag[DIAG_GAIN + 1];
    v->crossing_left = s->diag[DIAG_CROSSING];
    v->crossing_right = s->diag[DIAG_CROSSING + 1];
    v->lost_left = s->counts[COUNT_LOST_LEFT];
    v->lost_right = s->counts[COUNT_LOST_RIGHT];
    v->degenerate_left = s->counts[COUNT_DEGENERATE_LEFT];
    v->degenerate_right = s->counts[COUNT_DEGENERATE_RIGHT];
    v->saturated = s->counts[COUNT_SATURATED];
    v->skipped_frames = s->counts[COUNT_SKIPPED];
    v->noisy_frames = s->counts[COUNT_NOISY];
}

/* ---- FMU state ---- */

static int flag(fmi2Boolean b) { return b == fmi2True || b == fmi2False; }

static int finite_array(const double *x, size_t n) {
    for (size_t i = 0; i < n; i++)
        if (!isfinite(x[i])) return 0;
    return 1;
}

/* Checks one estimator and its ring; returns a description of what is wrong, or NULL. */
static const char *check_estimator(const Estimator *e, const WindowFrame *ring, int capacity,
                                   int fixed_window) {
    if (!(e->head >= 0 && e->head < capacity) || !(e->window >= 2 && e->window <= capacity) ||
        (fixed_window && e->window != fixed_window) || !(e->count >= 0 && e->count <= e->window))
        return "window ring head, count or window out of range";
    if (!flag(e->trend) || (fixed_window && e->trend))
        return "trend flag must be fmi2True or fmi2False (and off for the probe)";
    if (!(e->seed_weight > 0.0) || !isfinite(e->seed_weight) || !(e->trend_weight > 0.0) ||
        !isfinite(e->trend_weight))
        return "seed and trend weights must be finite and > 0";
    for (int k = 0; k < capacity; k++) {
        const WindowFrame *f = &ring[k];
        if (!flag(f->valid) || f->unused != 0 || !finite_array(f->u, 2) ||
            !finite_array(f->dp, 2))
            return "window frames must hold finite numbers and flags fmi2True or fmi2False";
    }
    return NULL;
}

static const char *check_image(ModelInstance *inst, int side) {
    const ImageState *im = &inst->d.s.image[side];
    const Variables *v = &inst->d.v;
    const char *problem = check_estimator(&im->estimator, im->ring, MAX_WINDOW, 0);
    if (problem) return problem;
    problem = check_estimator(&im->probe, im->probe_ring, PROBE_WINDOW, PROBE_WINDOW);
    if (problem) return problem;
    if (!flag(im->has_previous_residual) || !flag(im->has_position) || !flag(im->has_detection) ||
        !flag(im->noisy) || !flag(im->measured) || !flag(im->has_curve) || im->unused != 0)
        return "flags must be fmi2True or fmi2False";
    if (im->noise_count < 0 || im->noise_count > INT_MAX - 1) return "noise sample count < 0";
    double scalars[] = {im->lag_product, im->square, im->variance, im->sigma, im->gain,
                        im->lateral_gain};
    if (!finite_array(scalars, sizeof(scalars) / sizeof(scalars[0])) ||
        !finite_array(im->previous_residual, 2) || !finite_array(im->position, 2) ||
        !finite_array(im->detection, 2) || !finite_array(&im->jacobian[0][0], 4) ||
        !finite_array(im->drift, 2) || !finite_array(&im->markers[0][0], 2 * MARKER_COUNT))
        return "numbers must be finite";
    if (im->square < 0.0 || im->variance < 0.0)
        return "variances must be >= 0";
    if (im->sigma < 0.0 || im->sigma > (double)(v->marker_count - 1))
        return "the path parameter sigma must lie in [0, marker_count - 1]";
    if (im->has_curve) {
        /* the markers must make a path: build it into the spare slot (the current one stays) */
        PathCurve *spare = &inst->cache.curves[side][1 - inst->cache.current[side]];
        if (curve_build(spare, im->markers, (int)v->marker_count) != 0)
            return "the markers of the path curve make no finite path of 2 or more points";
    }
    return NULL;
}

/* All zero: the internal state of an instance that was never initialized (or was reset). */
static int pristine(const ModelInternal *s) {
    const unsigned char *byte = (const unsigned char *)s;
    for (size_t k = 0; k < sizeof(*s); k++)
        if (byte[k]) return 0;
    return 1;
}

static const char *check_calibration(const SelfCalibration *c) {
    if (!(c->head >= 0 && c->head < CALIBRATION_WINDOW) ||
        !(c->count >= 0 && c->count <= CALIBRATION_WINDOW))
        return "frame ring head or count out of range";
    if (!flag(c->started) || c->unused != 0) return "flags must be fmi2True or fmi2False";
    if (!finite_array(c->params, 12)) return "pose parameters must be finite";
    for (int k = 0; k < CALIBRATION_WINDOW; k++) {
        const CalibrationFrame *f = &c->frames[k];
        if (!flag(f->seen[0]) || !flag(f->seen[1]) || !finite_array(f->tilts, 2) ||
            !finite_array(f->beam, 3) || !finite_array(&f->points[0][0], 4) ||
            !isfinite(f->depth))
            return "frames must hold finite numbers and flags fmi2True or fmi2False";
    }
    return NULL;
}

fmi2Status model_check_state(ModelInstance *inst, const char *function) {
    const ModelInternal *s = &inst->d.s;
    const char *problem = NULL;
    char where[64] = "";
    inst->cache.built[0] = inst->cache.built[1] = 0;  /* rebuilt from the state, not trusted */
    if (!(inst->d.state & STATES_INITIALIZED) && pristine(s)) return fmi2OK;
    if (!(inst->cache.current[0] == 0 || inst->cache.current[0] == 1))
        inst->cache.current[0] = 0;
    if (!(inst->cache.current[1] == 0 || inst->cache.current[1] == 1))
        inst->cache.current[1] = 0;
    for (int side = 0; side < 2 && !problem; side++) {
        problem = check_image(inst, side);
        if (problem) snprintf(where, sizeof(where), "%s image: ", SIDE_NAMES[side]);
    }
    if (!problem) {
        problem = check_calibration(&s->calibration);
        if (problem) snprintf(where, sizeof(where), "self-calibration: ");
    }
    if (!problem) {
        if (!flag(s->has_angles) || !flag(s->started) || !flag(s->finished) || s->unused != 0 ||
            (s->finished && !s->started))
            problem = "flags must be fmi2True or fmi2False (finished only once started)";
        else if (!finite_array(s->angles, 2) || !finite_array(s->command, 4) ||
                 !finite_array(s->tilt_step, 2) ||
                 !finite_array(s->diag, DIAGNOSTICS) || !isfinite(s->last_step_start))
            problem = "tilts, command and diagnostics must be finite";
        else if (s->command[2] < 0.0 || s->command[3] < 0.0)
            problem = "the commanded velocities must be >= 0";
        else if (!(s->frames_passed >= 0 && s->frames_passed <= MAX_FRAMES))
            problem = "the frame counter must be in [0, 2147483647]";
    }
    for (int k = 0; k < COUNTS && !problem; k++)
        if (s->counts[k] < 0 || s->counts[k] > s->frames_passed)
            problem = "event counters must lie in [0, frames passed]";
    if (!problem && (inst->d.state & STATES_INITIALIZED)) {
        /* the frames passed are those up to the start of the last doStep */
        double start = inst->d.start_time, t = inst->d.time;
        if (t == start) {
            if (s->frames_passed != 0 || s->last_step_start != start)
                problem = "no frame can have passed before the first doStep";
        } else if (!(s->last_step_start >= start && s->last_step_start < t)) {
            problem = "the last doStep must start in [start time, time)";
        } else if (s->frames_passed != frames_until(inst, s->last_step_start)) {
            problem = "the frames passed disagree with frame_rate, the start time and the last "
                      "doStep";
        }
    }
    if (problem) {
        log_error(inst, "%s: damaged state: %s%s", function, where, problem);
        return fmi2Error;
    }
    return fmi2OK;
}
