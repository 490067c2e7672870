/* The learned-Jacobian control law of one camera frame, ported from
 * controllers/learned_jacobian.py with controllers/jacobian.py, spot_filter.py, mount.py,
 * trifocal.py and path.py (path_curve.c). Each function names the Python it follows; the order
 * of floating-point operations is kept where it can matter. Equations: README.md. */
#include <math.h>
#include <stdio.h>
#include <string.h>
#include "geometry.h"
#include "law.h"
#include "path_curve.h"
#include "self_calibration.h"

/* controllers/learned_jacobian.py */
#define TRACKING_MARGIN_PX 10.0
#define NOISE_CLEAN 0.01
#define NOISE_NOISY 0.05
#define NOISE_SAMPLES 4
#define START_TREND_WEIGHT 1.0
#define START_SEED_WEIGHT 0.3
#define DAMPING 0.02
#define TRUST_STEPS 4.0
/* controllers/spot_filter.py: DetectionNoise(memory=20), SpotFilter(floor=0.01) */
#define NOISE_RATE (1.0 / 20.0)
#define FILTER_FLOOR 0.01
/* controllers/jacobian.py defaults of the probe */
#define PROBE_SEED_WEIGHT 1e-6
/* controllers/path.py closest(window=2.0) */
#define CLOSEST_WINDOW 2.0

/* What the law derives from its parameters each frame (not state). */
typedef struct {
    Mat3 fundamental[2];    /* 0F_i = [0t_i]x 0R_i K_i^-1 */
    double mm_per_px[2];
    double period;          /* T (s) */
    double tilt_scale;      /* v0 T / working distance / 2 (rad) */
    Mount mount;
    CalibrationModel model; /* the self-calibration's rough start (model.mount -> mount) */
} Geometry;

static void camera_of(const Variables *v, int side, double k[4], double r[3], double t[3]) {
    if (side == SIDE_LEFT) {
        double kk[4] = {v->left_fx, v->left_fy, v->left_cx, v->left_cy};
        double rr[3] = {v->left_rotation_x, v->left_rotation_y, v->left_rotation_z};
        double tt[3] = {v->left_translation_x, v->left_translation_y, v->left_translation_z};
        memcpy(k, kk, sizeof(kk)); memcpy(r, rr, sizeof(rr)); memcpy(t, tt, sizeof(tt));
    } else {
        double kk[4] = {v->right_fx, v->right_fy, v->right_cx, v->right_cy};
        double rr[3] = {v->right_rotation_x, v->right_rotation_y, v->right_rotation_z};
        double tt[3] = {v->right_translation_x, v->right_translation_y, v->right_translation_z};
        memcpy(k, kk, sizeof(kk)); memcpy(r, rr, sizeof(rr)); memcpy(t, tt, sizeof(tt));
    }
}

static int geometry(const Variables *v, Geometry *g) {
    for (int side = 0; side < 2; side++) {
        double k[4], rv[3], t[3];
        camera_of(v, side, k, rv, t);
        /* np.linalg.inv(K) of K = [[fx, 0, cx], [0, fy, cy], [0, 0, 1]] */
        double ix = 1.0 / k[0], iy = 1.0 / k[1];
        Mat3 k_inverse = {{{ix, 0.0, -k[2] * ix}, {0.0, iy, -k[3] * iy}, {0.0, 0.0, 1.0}}};
        Mat3 r = rodrigues(rv), tx = skew3(t), tr = matmul3(&tx, &r);
        g->fundamental[side] = matmul3(&tr, &k_inverse);
        g->model.rotation[side] = r;
        memcpy(g->model.centre[side], t, sizeof(g->model.centre[side]));
        memcpy(g->model.k[side], k, sizeof(g->model.k[side]));
        g->mm_per_px[side] = v->working_distance * 1e3 / sqrt(k[0] * k[1]);
    }
    g->period = 1.0 / v->frame_rate;
    g->tilt_scale = v->speed * g->period / v->working_distance / 2.0;
    g->model.mount = &g->mount;
    g->model.working_distance = v->working_distance;
    double laser[3] = {v->mount_laser_x, v->mount_laser_y, v->mount_laser_z};
    double rotation[3] = {v->mount_rotation_x, v->mount_rotation_y, v->mount_rotation_z};
    return mount_init(&g->mount, laser, rotation);
}

int law_check_parameters(const Variables *v, char *error, size_t size) {
    struct { const char *name; double value; } positive[] = {
        {"speed", v->speed}, {"lateral_gain", v->lateral_gain},
        {"noisy_lateral_gain", v->noisy_lateral_gain}, {"seed_weight", v->seed_weight},
        {"noisy_seed_weight", v->noisy_seed_weight},
        {"trend_weight", v->trend_weight}, {"working_distance", v->working_distance},
        {"left_fx", v->left_fx}, {"left_fy", v->left_fy}, {"right_fx", v->right_fx},
        {"right_fy", v->right_fy}};
    for (size_t i = 0; i < sizeof(positive) / sizeof(positive[0]); i++)
        if (!(positive[i].value > 0.0)) {
            snprintf(error, size, "%s must be > 0, got %.16g", positive[i].name,
                     positive[i].value);
            return -1;
        }
    if (v->marker_count < 2 || v->marker_count > MARKER_COUNT) {
        snprintf(error, size, "marker_count must be in [2, %d] (the markers built in), got %d",
                 MARKER_COUNT, (int)v->marker_count);
        return -1;
    }
    if (v->window < 2 || v->window > MAX_SETTING_WINDOW || v->noisy_window < 2 ||
        v->noisy_window > MAX_SETTING_WINDOW) {
        snprintf(error, size, "window and noisy_window must be in [2, %d], got %d and %d",
                 MAX_SETTING_WINDOW, (int)v->window, (int)v->noisy_window);
        return -1;
    }
    double laser[3] = {v->mount_laser_x, v->mount_laser_y, v->mount_laser_z};
    double norm = sqrt(dot3(laser, laser));
    if (!(norm >= 1e-12) || !isfinite(norm)) {
        snprintf(error, size, "mount_laser_x/y/z must have a finite length >= 1e-12, got "
                              "%.16g", norm);
        return -1;
    }
    Geometry g;
    double rotation[3] = {v->mount_rotation_x, v->mount_rotation_y, v->mount_rotation_z};
    if (!isfinite(sqrt(dot3(rotation, rotation))) || geometry(v, &g) != 0) {
        snprintf(error, size, "the mount (mount_laser, mount_rotation) gives no tilt axis: the "
                              "beam at zero tilt does not turn with tilt A");
        return -1;
    }
    for (int side = 0; side < 2; side++)
        for (int i = 0; i < 3; i++)
            for (int j = 0; j < 3; j++)
                if (!isfinite(g.fundamental[side].m[i][j])) {
                    snprintf(error, size, "the %s camera's calibration gives a fundamental "
                                          "matrix that is not finite",
                             side == SIDE_LEFT ? "left" : "right");
                    return -1;
                }
    for (int side = 0; side < 2; side++)
        if (!(g.mm_per_px[side] > 0.0) || !isfinite(g.mm_per_px[side])) {
            snprintf(error, size, "working_distance * 1e3 / sqrt(%s_fx * %s_fy) (mm per px) must "
                                  "be a finite number > 0, got %.16g",
                     side == SIDE_LEFT ? "left" : "right", side == SIDE_LEFT ? "left" : "right",
                     g.mm_per_px[side]);
            return -1;
        }
    if (!(g.tilt_scale > 0.0) || !isfinite(g.tilt_scale)) {
        snprintf(error, size, "speed / frame_rate / working_distance / 2 (the typical tilt "
                              "step) must be a finite number > 0, got %.16g", g.tilt_scale);
        return -1;
    }
    return 0;
}

/* ---- the estimator (controllers/jacobian.py ImageJacobianEstimator) ---- */

static void estimator_reset(Estimator *e, int window, double seed_weight, double trend_weight,
                            int trend) {
    e->seed_weight = seed_weight;
    e->trend_weight = trend_weight;
    e->head = 0;
    e->count = 0;
    e->window = window < 2 ? 2 : window;
    e->trend = trend ? fmi2True : fmi2False;
}

static void estimator_set_window(Estimator *e, int window, int capacity) {
    e->window = window < 2 ? 2 : window > capacity ? capacity : window;
    while (e->count > e->window) {
        e->head = (e->head + 1) % capacity;
        e->count--;
    }
}

static int estimator_settled(const Estimator *e, const WindowFrame *ring, int capacity) {
    if (e->count != e->window) return 0;
    for (int k = 0; k < e->count; k++)
        if (!ring[(e->head + k) % capacity].valid) return 0;
    return 1;
}

/* update(dq, dp) (u = dq / tilt_scale) or forget() (dq = NULL). */
static void estimator_push(Estimator *e, WindowFrame *ring, int capacity, double tilt_scale,
                           const double dq[2], const double dp[2]) {
    WindowFrame *f = &ring[(e->head + e->count) % capacity];
    memset(f, 0, sizeof(*f));
    if (dq) {
        f->u[0] = dq[0] / tilt_scale;
        f->u[1] = dq[1] / tilt_scale;
        f->dp[0] = dp[0];
        f->dp[1] = dp[1];
        f->valid = fmi2True;
    }
    if (e->count < e->window) e->count++;
    else e->head = (e->head + 1) % capacity;
}

/* estimate(seed): J at the latest frame, J + J' at the next, and c. Returns 0 or -1. */
static int estimator_estimate(const Estimator *e, const WindowFrame *ring, int capacity,
                              double tilt_scale, int drift, double seed[2][2],
                              double latest[2][2], double next[2][2], double c[2]) {
    int size = 2 + 2 * (e->trend != 0) + (drift != 0);
    double normal[5][5] = {{0}}, rhs[5][2] = {{0}};
    for (int i = 0; i < size; i++) normal[i][i] = e->seed_weight;
    if (e->trend) normal[2][2] = normal[3][3] = e->trend_weight;
    for (int i = 0; i < 2; i++)
        for (int j = 0; j < 2; j++) rhs[i][j] = e->seed_weight * (seed[j][i] * tilt_scale);
    int last = e->count - 1;
    for (int k = 0; k < e->count; k++) {
        const WindowFrame *f = &ring[(e->head + k) % capacity];
        if (!f->valid) continue;
        double age = (double)(k - last), x[5];
        int n = 0;
        x[n++] = f->u[0];
        x[n++] = f->u[1];
        if (e->trend) { x[n++] = age * f->u[0]; x[n++] = age * f->u[1]; }
        if (drift) x[n++] = 1.0;
        for (int i = 0; i < size; i++) {
            for (int j = 0; j < size; j++) normal[i][j] += x[i] * x[j];
            for (int j = 0; j < 2; j++) rhs[i][j] += x[i] * f->dp[j];
        }
    }
    if (solve_lu(size, normal, rhs) != 0) return -1;
    for (int j = 0; j < 2; j++)
        for (int i = 0; i < 2; i++) {
            latest[j][i] = rhs[i][j] / tilt_scale;
            double rate = e->trend ? rhs[2 + i][j] / tilt_scale : 0.0;
            next[j][i] = latest[j][i] + rate;
        }
    c[0] = drift ? rhs[size - 1][0] : 0.0;
    c[1] = drift ? rhs[size - 1][1] : 0.0;
    return 0;
}

/* ---- detection noise and the spot filter (controllers/spot_filter.py) ---- */

static void noise_update(ImageState *im, const double *residual) {
    if (residual && im->has_previous_residual) {
        im->noise_count++;
        double rate = fmax(NOISE_RATE, 1.0 / im->noise_count);
        double lag = residual[0] * im->previous_residual[0] +
                     residual[1] * im->previous_residual[1];
        double square = residual[0] * residual[0] + residual[1] * residual[1];
        im->lag_product += rate * (lag - im->lag_product);
        im->square += rate * (square - im->square);
    }
    im->has_previous_residual = residual ? fmi2True : fmi2False;
    im->previous_residual[0] = residual ? residual[0] : 0.0;
    im->previous_residual[1] = residual ? residual[1] : 0.0;
}

static double noise_variance(const ImageState *im) { return fmax(0.0, -im->lag_product / 2.0); }

static double noise_model_variance(const ImageState *im) {
    return fmax(0.0, im->square / 2.0 - 2.0 * noise_variance(im));
}

static void filter_reset(ImageState *im, const double p[2]) {
    im->position[0] = p[0];
    im->position[1] = p[1];
    im->variance = 0.0;
    im->has_position = fmi2True;
}

static void filter_predict(ImageState *im, const double motion[2], double model_variance) {
    if (!im->has_position) return;
    im->position[0] = im->position[0] + motion[0];
    im->position[1] = im->position[1] + motion[1];
    im->variance += model_variance + FILTER_FLOOR * FILTER_FLOOR;
}

static double filter_correct(ImageState *im, const double detection[2], double noise) {
    if (!im->has_position) {
        filter_reset(im, detection);
        return 1.0;
    }
    double gain = noise > 0 ? im->variance / (im->variance + noise) : 1.0;
    im->position[0] = im->position[0] + gain * (detection[0] - im->position[0]);
    im->position[1] = im->position[1] + gain * (detection[1] - im->position[1]);
    im->variance *= 1.0 - gain;
    return gain;
}

/* ---- the seed and the crossing (controllers/trifocal.py) ---- */

static void view_plane_jacobian(const Mat3 *f, const double p[2], const double beam[3],
                                double bj[3][2], double out[2][2]) {
    double pixel[3] = {p[0], p[1], 1.0}, h[3], across[2];
    matvec3(f, pixel, h);
    for (int c = 0; c < 2; c++)
        across[c] = f->m[0][c] * beam[0] + f->m[1][c] * beam[1] + f->m[2][c] * beam[2];
    double norm2 = across[0] * across[0] + across[1] * across[1];
    if (norm2 == 0.0) {
        memset(out, 0, sizeof(double) * 4);
        return;
    }
    double hb[2];
    for (int c = 0; c < 2; c++) hb[c] = h[0] * bj[0][c] + h[1] * bj[1][c] + h[2] * bj[2][c];
    for (int i = 0; i < 2; i++)
        for (int j = 0; j < 2; j++) out[i][j] = -(across[i] * hb[j]) / norm2;
}

/* epipolar_crossing: |sin| of the angle between velocity and the mirror's epipolar line. The
 * line is the null direction of [h]x F[:, :2] (rank one): the eigenvector of its Gram matrix
 * for the smaller eigenvalue, where numpy takes the last right singular vector. */
static double epipolar_crossing(const Mat3 *f, const double p[2], const double velocity[2]) {
    double pixel[3] = {p[0], p[1], 1.0}, h[3];
    matvec3(f, pixel, h);
    Mat3 hx = skew3(h);
    double s[3][2];
    for (int i = 0; i < 3; i++)
        for (int c = 0; c < 2; c++)
            s[i][c] = hx.m[i][0] * f->m[0][c] + hx.m[i][1] * f->m[1][c] + hx.m[i][2] * f->m[2][c];
    double p00 = 0.0, p11 = 0.0, p01 = 0.0;
    for (int i = 0; i < 3; i++) {
        p00 += s[i][0] * s[i][0];
        p11 += s[i][1] * s[i][1];
        p01 += s[i][0] * s[i][1];
    }
    double theta = 0.5 * atan2(2.0 * p01, p00 - p11);   /* the major axis */
    double along[2] = {-sin(theta), cos(theta)};         /* the minor one */
    double speed = hypot(velocity[0], velocity[1]);
    if (speed == 0.0) return 0.0;
    double unit[2] = {velocity[0] / speed, velocity[1] / speed};
    return fabs(unit[0] * along[1] - unit[1] * along[0]);
}

/* ---- the law ---- */

void law_reset(const Variables *v, ModelInternal *s) {
    memset(s, 0, sizeof(*s));
    for (int side = 0; side < 2; side++) {
        ImageState *im = &s->image[side];
        estimator_reset(&im->estimator, (int)v->window, v->seed_weight, v->trend_weight,
                        v->trend);
        estimator_reset(&im->probe, PROBE_WINDOW, PROBE_SEED_WEIGHT, PROBE_SEED_WEIGHT, 0);
        im->gain = 1.0;
        im->lateral_gain = 1.0;
    }
    s->command[0] = v->initial_target_a;
    s->command[1] = v->initial_target_b;
}

static int same_markers(const double (*a)[2], const double *b, int n) {
    for (int i = 0; i < n; i++)
        if (!(a[i][0] == b[2 * i] && a[i][1] == b[2 * i + 1])) return 0;
    return 1;
}

const PathCurve *law_curve(const Variables *v, const ModelInternal *s, ModelCache *cache,
                           int side) {
    const ImageState *im = &s->image[side];
    int n = (int)v->marker_count;
    if (!im->has_curve) return NULL;
    PathCurve *current = &cache->curves[side][cache->current[side]];
    if (cache->built[side] && cache->built_count[side] == n &&
        same_markers(im->markers, &cache->built_from[side][0][0], n))
        return current;
    cache->built[side] = 0;
    if (curve_build(current, im->markers, n) != 0) return NULL;
    memcpy(cache->built_from[side], im->markers, sizeof(double) * 2 * (size_t)n);
    cache->built_count[side] = n;
    cache->built[side] = 1;
    return current;
}

/* _adapt_to_noise */
static void adapt_to_noise(const Variables *v, const Geometry *g, ImageState *im) {
    double least = fmin(g->mm_per_px[0], g->mm_per_px[1]);
    double motion = v->speed * g->period * 1e3 / least;
    double ratio = sqrt(noise_variance(im)) / motion;
    double blend = (ratio - NOISE_CLEAN) / (NOISE_NOISY - NOISE_CLEAN);
    blend = !(blend > 0.0) ? 0.0 : blend > 1.0 ? 1.0 : blend;  /* NaN (no motion) -> 0 */
    int measured = im->noise_count >= NOISE_SAMPLES;
    if (!measured) blend = 0.0;
    im->estimator.trend_weight = measured ? v->trend_weight : START_TREND_WEIGHT;
    im->measured = measured ? fmi2True : fmi2False;
    double window = (double)v->window + blend * (double)(v->noisy_window - v->window);
    if (blend >= 1.0)
        window = (double)v->noisy_window * fmin(2.0, 1.0 + (ratio - NOISE_NOISY) / 0.15);
    double rounded = rint(window);  /* Python's round(): half to even */
    estimator_set_window(&im->estimator, !(rounded >= 2.0) ? 2 : rounded > MAX_WINDOW
                                             ? MAX_WINDOW : (int)rounded, MAX_WINDOW);
    im->noisy = blend >= 0.5 ? fmi2True : fmi2False;
    im->estimator.trend = v->trend && !im->noisy ? fmi2True : fmi2False;
    im->lateral_gain = v->lateral_gain + blend * (v->noisy_lateral_gain - v->lateral_gain);
}

/* _observe for one side; returns 0 or -1 (a singular estimate). */
static int observe(const Variables *v, const Geometry *g, ModelInternal *s, int side,
                   const Observation *obs, const double *moved, double (*model_seed)[2]) {
    ImageState *im = &s->image[side];
    int seen = obs->visible[side];
    const double *detection = seen ? obs->spot[side] : NULL;
    if (!seen) s->counts[side == SIDE_LEFT ? COUNT_LOST_LEFT : COUNT_LOST_RIGHT]++;
    int learnable = moved && seen && im->has_detection;
    double residual[2], *has_residual = NULL;
    if (learnable) {
        double displacement[2] = {detection[0] - im->detection[0],
                                  detection[1] - im->detection[1]};
        if (estimator_settled(&im->probe, im->probe_ring, PROBE_WINDOW)) {
            double zero[2][2] = {{0}}, latest[2][2], next[2][2], c[2];
            if (estimator_estimate(&im->probe, im->probe_ring, PROBE_WINDOW, g->tilt_scale, 0,
                                   zero, latest, next, c) != 0) return -1;
            for (int i = 0; i < 2; i++)
                residual[i] = displacement[i] - (next[i][0] * moved[0] + next[i][1] * moved[1]);
            has_residual = residual;
        }
        estimator_push(&im->estimator, im->ring, MAX_WINDOW, g->tilt_scale, moved, displacement);
        estimator_push(&im->probe, im->probe_ring, PROBE_WINDOW, g->tilt_scale, moved,
                       displacement);
    } else {
        estimator_push(&im->estimator, im->ring, MAX_WINDOW, g->tilt_scale, NULL, NULL);
        estimator_push(&im->probe, im->probe_ring, PROBE_WINDOW, g->tilt_scale, NULL, NULL);
    }
    noise_update(im, has_residual);
    adapt_to_noise(v, g, im);
    double anchor[2];
    const double *from = im->has_position ? im->position : detection ? detection
                                                                    : obs->spot[side];
    anchor[0] = from[0];
    anchor[1] = from[1];
    double seed[2][2], latest[2][2];
    if (model_seed) {  /* the self-calibrated model's Jacobian replaces the rough seed */
        im->estimator.seed_weight = v->noisy_seed_weight;
        memcpy(seed, model_seed, sizeof(seed));
    } else {  /* until the noise is measured, lean on the rough map: few frames, maybe noisy */
        im->estimator.seed_weight = im->measured ? v->seed_weight : START_SEED_WEIGHT;
        double beam[3], bj[3][2];
        mount_beam(&g->mount, obs->angles, beam, bj);
        view_plane_jacobian(&g->fundamental[side], anchor, beam, bj, seed);
    }
    if (estimator_estimate(&im->estimator, im->ring, MAX_WINDOW, g->tilt_scale, v->drift, seed,
                           latest, im->jacobian, im->drift) != 0) return -1;
    if (moved) {
        int settled = estimator_settled(&im->estimator, im->ring, MAX_WINDOW) &&
                      im->noise_count > 0;
        double model_variance = settled ? noise_model_variance(im) : 1e6;
        double motion[2];
        for (int i = 0; i < 2; i++)
            motion[i] = (latest[i][0] * moved[0] + latest[i][1] * moved[1]) + im->drift[i];
        filter_predict(im, motion, model_variance);
    }
    if (seen) {
        if (v->spot_filter) im->gain = filter_correct(im, detection, noise_variance(im));
        else filter_reset(im, detection);
    } else if (!im->has_position) {
        filter_reset(im, anchor);
    }
    im->has_detection = seen ? fmi2True : fmi2False;
    im->detection[0] = seen ? detection[0] : 0.0;
    im->detection[1] = seen ? detection[1] : 0.0;
    return 0;
}

/* _solve: the damped least-squares tilt step through both images, in a trust region. */
static void solve_step(const Geometry *g, const ModelInternal *s, double targets[2][2],
                       double step[2]) {
    double a[4][2], b[4];
    for (int side = 0; side < 2; side++) {
        const ImageState *im = &s->image[side];
        double weight = 1.0 / sqrt(im->variance + noise_variance(im) + 0.01);
        for (int i = 0; i < 2; i++) {
            a[2 * side + i][0] = weight * im->jacobian[i][0];
            a[2 * side + i][1] = weight * im->jacobian[i][1];
            b[2 * side + i] = weight * targets[side][i];
        }
    }
    double ata[2][2] = {{0}}, atb[2] = {0};
    for (int i = 0; i < 2; i++) {
        for (int j = 0; j < 2; j++)
            for (int k = 0; k < 4; k++) ata[i][j] += a[k][i] * a[k][j];
        for (int k = 0; k < 4; k++) atb[i] += a[k][i] * b[k];
    }
    /* the largest singular value of a: the root of the Gram matrix's larger eigenvalue */
    double largest = 0.5 * (ata[0][0] + ata[1][1]) +
                     hypot(0.5 * (ata[0][0] - ata[1][1]), ata[0][1]);
    double singular = sqrt(fmax(largest, 0.0));
    step[0] = step[1] = 0.0;
    if (!(singular > 0.0)) return;
    double damping = (DAMPING * singular) * (DAMPING * singular);
    double m[5][5] = {{ata[0][0] + damping, ata[0][1] + 0.0}, {ata[1][0] + 0.0,
                                                              ata[1][1] + damping}};
    double x[5][2] = {{atb[0], 0.0}, {atb[1], 0.0}};
    if (solve_lu(2, m, x) != 0) return;
    step[0] = x[0][0];
    step[1] = x[1][0];
    double norm = sqrt(step[0] * step[0] + step[1] * step[1]);
    double limit = TRUST_STEPS * g->tilt_scale;
    if (norm > limit) {
        step[0] = step[0] * (limit / norm);
        step[1] = step[1] * (limit / norm);
    }
}

/* _command: MOV angles + step at VEL |step| / T, clamped to the travel. */
static void command(const Variables *v, const Geometry *g, ModelInternal *s,
                    const double angles[2], const double step[2]) {
    double limit = v->travel_limit, target[2] = {angles[0] + step[0], angles[1] + step[1]};
    if (fabs(target[0]) > limit || fabs(target[1]) > limit) {
        s->counts[COUNT_SATURATED]++;
        for (int i = 0; i < 2; i++) target[i] = target[i] < -limit ? -limit : target[i] > limit
                                                                             ? limit : target[i];
    }
    s->angles[0] = angles[0];
    s->angles[1] = angles[1];
    s->has_angles = fmi2True;
    s->tilt_step[0] = target[0] - angles[0];
    s->tilt_step[1] = target[1] - angles[1];
    for (int i = 0; i < 2; i++) {
        s->command[i] = target[i];
        s->command[2 + i] = fmax(fabs(target[i] - angles[i]) / g->period, 1e-9);
    }
}

static int finite_state(const ModelInternal *s) {
    for (int i = 0; i < 4; i++)
        if (!isfinite(s->command[i])) return 0;
    for (int i = 0; i < DIAGNOSTICS; i++)
        if (!isfinite(s->diag[i])) return 0;
    for (int side = 0; side < 2; side++) {
        const ImageState *im = &s->image[side];
        if (!isfinite(im->position[0]) || !isfinite(im->position[1]) ||
            !isfinite(im->variance) || !isfinite(im->sigma) || !isfinite(im->lag_product) ||
            !isfinite(im->square))
            return 0;
        for (int i = 0; i < 2; i++)
            if (!isfinite(im->jacobian[i][0]) || !isfinite(im->jacobian[i][1]) ||
                !isfinite(im->drift[i]))
                return 0;
    }
    return 1;
}

int law_frame(const Variables *v, ModelInternal *s, ModelCache *cache, const Observation *obs,
              char *error, size_t error_size) {
    static const char *const names[2] = {"left", "right"};
    Geometry g;
    if (geometry(v, &g) != 0) {
        snprintf(error, error_size, "the mount gives no tilt axis");
        return -1;
    }
    int n = obs->marker_count;
    /* set_markers: the path curve through this frame's markers, rebuilt when they moved */
    const PathCurve *curves[2], *previous[2] = {NULL, NULL};
    for (int side = 0; side < 2; side++) {
        ImageState *im = &s->image[side];
        const PathCurve *old = law_curve(v, s, cache, side);
        if (old && same_markers(obs->markers[side], &im->markers[0][0], n)) {
            curves[side] = old;
            continue;
        }
        int slot = old ? 1 - cache->current[side] : cache->current[side];
        int built = curve_build(&cache->curves[side][slot], obs->markers[side], n);
        if (built != 0) {
            snprintf(error, error_size, "the %s image's %d markers %s", names[side], n,
                     built == -1 ? "hold fewer than 2 distinct points: no path to follow"
                                 : "give a path curve that is not finite (pixels too large)");
            return -1;
        }
        previous[side] = old;
        curves[side] = &cache->curves[side][slot];
        cache->current[side] = slot;
        memcpy(im->markers, obs->markers[side], sizeof(double) * 2 * (size_t)n);
        memcpy(cache->built_from[side], obs->markers[side], sizeof(double) * 2 * (size_t)n);
        cache->built_count[side] = n;
        cache->built[side] = 1;
        im->has_curve = fmi2True;
    }
    double moved_values[2], *moved = NULL;
    if (s->has_angles) {
        moved_values[0] = obs->angles[0] - s->angles[0];
        moved_values[1] = obs->angles[1] - s->angles[1];
        moved = moved_values;
    }
    /* _model_seeds: with noisy detections, the self-calibrated model's Jacobians at the middle
     * of the next step (the last one repeated), refined with this frame */
    const double *spots[2] = {obs->visible[0] ? obs->spot[0] : NULL,
                              obs->visible[1] ? obs->spot[1] : NULL};
    double beam[3], bj[3][2], seeds[2][2][2];
    mount_beam(&g.mount, obs->angles, beam, bj);
    selfcal_add(&s->calibration, &g.model, obs->angles, beam, spots);
    int noisy = s->image[0].noisy || s->image[1].noisy, seeded = 0;
    if (noisy) s->counts[COUNT_NOISY]++;
    if (v->self_calibration && noisy && selfcal_ready(&s->calibration)) {
        double noise = fmax(sqrt(noise_variance(&s->image[0])),
                            sqrt(noise_variance(&s->image[1])));
        double at[2] = {obs->angles[0] + s->tilt_step[0] / 2, obs->angles[1] + s->tilt_step[1] / 2};
        if (selfcal_refine(&s->calibration, &g.model, noise) != 0 ||
            selfcal_jacobian(&s->calibration, &g.model, at, seeds[0], seeds[1]) != 0) {
            snprintf(error, error_size, "the self-calibration's normal equations are singular or "
                                        "not finite");
            return -1;
        }
        seeded = 1;
    }
    for (int side = 0; side < 2; side++)
        if (observe(v, &g, s, side, obs, moved, seeded ? seeds[side] : NULL) != 0) {
            snprintf(error, error_size, "the %s image's Jacobian estimate is singular",
                     names[side]);
            return -1;
        }
    CurvePoint closest[2];
    for (int side = 0; side < 2; side++) {
        ImageState *im = &s->image[side];
        curve_closest(curves[side], im->position, im->sigma, CLOSEST_WINDOW,
                      TRACKING_MARGIN_PX, cache->gaps, cache->bounds, &closest[side]);
        im->sigma = closest[side].sigma;
    }
    /* _progress */
    double sigma = (closest[0].sigma + closest[1].sigma) / 2.0, advance_side[2];
    for (int side = 0; side < 2; side++)
        advance_side[side] = v->speed * g.period * 1e3 / g.mm_per_px[side] /
                             fmax(closest[side].ds_dsigma, 1e-9);
    double advance = (advance_side[0] + advance_side[1]) / 2.0;
    double end = curve_end(curves[SIDE_LEFT]);
    s->counts[COUNT_COMMANDS]++;
    if (sigma + 0.25 * advance >= end) {  /* end of the path: stop where the mirror is */
        double zero[2] = {0.0, 0.0};
        command(v, &g, s, obs->angles, zero);
        s->finished = fmi2True;
        s->diag[DIAG_SIGMA] = sigma;
        if (!finite_state(s)) {
            snprintf(error, error_size, "the command is not finite");
            return -1;
        }
        return 0;
    }
    /* _targets */
    double ahead = fmin(sigma + advance, end), targets[2][2];
    for (int side = 0; side < 2; side++) {
        ImageState *im = &s->image[side];
        double goal[2];
        curve_point(curves[side], ahead, goal);
        if (previous[side]) {
            double before[2];
            curve_point(previous[side], ahead, before);
            goal[0] = goal[0] + goal[0] - before[0];
            goal[1] = goal[1] + goal[1] - before[1];
        }
        double k = im->lateral_gain;
        for (int i = 0; i < 2; i++) {
            double here = closest[side].point[i];
            targets[side][i] = goal[i] - here + k * (here - im->position[i]) - im->drift[i];
        }
    }
    double step[2];
    solve_step(&g, s, targets, step);
    for (int side = 0; side < 2; side++) {
        ImageState *im = &s->image[side];
        s->diag[DIAG_SIGMA_SIDE + side] = closest[side].sigma;
        s->diag[DIAG_DISTANCE + side] = closest[side].distance;
        s->diag[DIAG_ARC + side] = closest[side].s;
        s->diag[DIAG_NOISE + side] = sqrt(noise_variance(im));
        s->diag[DIAG_MODEL + side] = sqrt(noise_model_variance(im));
        s->diag[DIAG_GAIN + side] = im->gain;
        double velocity[2];
        for (int i = 0; i < 2; i++)
            velocity[i] = (im->jacobian[i][0] * step[0] + im->jacobian[i][1] * step[1]) /
                          g.period;
        double crossing = epipolar_crossing(&g.fundamental[side], im->position, velocity);
        s->diag[DIAG_CROSSING + side] = crossing;
        if (crossing < v->degenerate_crossing)
            s->counts[side == SIDE_LEFT ? COUNT_DEGENERATE_LEFT : COUNT_DEGENERATE_RIGHT]++;
    }
    s->diag[DIAG_SIGMA] = sigma;
    command(v, &g, s, obs->angles, step);
    if (!finite_state(s)) {
        snprintf(error, error_size, "the command or the controller's estimates are not finite "
                                    "(pixels or tilts too large)");
        return -1;
    }
    return 0;
}
