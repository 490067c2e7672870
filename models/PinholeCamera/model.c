/* PinholeCamera: OpenCV pinhole projection with lens distortion, sampled at a fixed frame rate
 * (sample and hold), delayed by whole frames, with seeded detection noise on the spot.
 * Equations, conventions and units: README.md beside this file. */
#include <limits.h>
#include <string.h>
#include "fmu_instance.h"
#include "vec3.h"

#define TWO_PI 6.283185307179586

/* A frame instant up to this fraction of a frame period after t_end still belongs to the step
 * ending at t_end: a master stepping exactly 1/frame_rate then takes one frame per step even when
 * its communication points are off by a few rounding errors. */
#define FRAME_TIME_TOLERANCE 1e-9

/* ---- detection noise: xoshiro256** seeded through splitmix64, state in ModelInternal ---- */

static uint64_t splitmix64(uint64_t *x) {
    uint64_t z = (*x += 0x9e3779b97f4a7c15ULL);
    z = (z ^ (z >> 30)) * 0xbf58476d1ce4e5b9ULL;
    z = (z ^ (z >> 27)) * 0x94d049bb133111ebULL;
    return z ^ (z >> 31);
}

static uint64_t rotl(uint64_t x, int k) { return (x << k) | (x >> (64 - k)); }

static uint64_t xoshiro256ss(uint64_t s[4]) {
    uint64_t result = rotl(s[1] * 5, 7) * 9, t = s[1] << 17;
    s[2] ^= s[0];
    s[3] ^= s[1];
    s[1] ^= s[2];
    s[0] ^= s[3];
    s[2] ^= t;
    s[3] = rotl(s[3], 45);
    return result;
}

/* Uniform in [0, 1) from the top 53 bits. */
static double uniform01(uint64_t s[4]) { return (double)(xoshiro256ss(s) >> 11) * 0x1.0p-53; }

/* splitmix64 spreads any seed (0 included) over the 256-bit state, never all zero. */
static void seed_noise(ModelInternal *s, fmi2Integer seed) {
    uint64_t x = (uint64_t)seed;
    for (int k = 0; k < 4; k++) s->rng[k] = splitmix64(&x);
}

/* The noise (du, dv) of one frame, px. Both numbers are drawn every frame, seen or not, so the
 * noise of frame k depends on the seed and k alone. */
static void draw_noise(ModelInstance *inst, double *du, double *dv) {
    const Variables *v = &inst->d.v;
    uint64_t *rng = inst->d.s.rng;
    double a = v->noise_amplitude;
    *du = *dv = 0.0;
    if (v->noise_type == NOISE_UNIFORM) {
        *du = a * (2.0 * uniform01(rng) - 1.0);
        *dv = a * (2.0 * uniform01(rng) - 1.0);
    } else if (v->noise_type == NOISE_GAUSSIAN) {
        /* Box-Muller, one pair per frame; 1 - U lies in (0, 1], so the log stays finite */
        double r = sqrt(-2.0 * log(1.0 - uniform01(rng))), phi = TWO_PI * uniform01(rng);
        *du = a * r * cos(phi);
        *dv = a * r * sin(phi);
    }
}

/* ---- projection ---- */

typedef struct {
    double u, v;     /* px; 0 unless in_front */
    int in_front;    /* Z_c > 0 and a finite projection */
} Pixel;

/* A world point to pixels, as cv2.projectPoints. Behind the camera (Z_c <= 0), or so close to
 * its plane that the distortion polynomial overflows, the point is not seen and u = v = 0. */
static Pixel project(const Variables *v, const Mat3 *r, Vec3 world) {
    Pixel p = {0.0, 0.0, 0};
    Vec3 c = vec3_add(mat3_apply(r, world), vec3(v->tvec_x, v->tvec_y, v->tvec_z));
    if (!(c.z > 0.0)) return p;
    double x = c.x / c.z, y = c.y / c.z, r2 = x * x + y * y;
    double radial = 1.0 + v->k1 * r2 + v->k2 * r2 * r2 + v->k3 * r2 * r2 * r2;
    double xd = x * radial + 2.0 * v->p1 * x * y + v->p2 * (r2 + 2.0 * x * x);
    double yd = y * radial + v->p1 * (r2 + 2.0 * y * y) + 2.0 * v->p2 * x * y;
    double u = v->fx * xd + v->cx, w = v->fy * yd + v->cy;
    if (!isfinite(u) || !isfinite(w)) return p;
    p.u = u;
    p.v = w;
    p.in_front = 1;
    return p;
}

/* Pixel centres sit at integers, so the sensor covers [-0.5, width - 0.5) x [-0.5, height - 0.5). */
static int in_image(const Variables *v, Pixel p) {
    return p.in_front && p.u >= -0.5 && p.u < v->width - 0.5 && p.v >= -0.5 &&
           p.v < v->height - 0.5;
}

/* The noise-free frame of the inputs as currently set (its time is set when it is taken). */
static void measure(const Variables *v, Measurement *m) {
    Mat3 r = mat3_from_rotation_vector(vec3(v->rvec_x, v->rvec_y, v->rvec_z));
    Pixel spot = project(v, &r, vec3(v->spot_x, v->spot_y, v->spot_z));
    m->time = 0.0;
    m->spot_u = spot.u;
    m->spot_v = spot.v;
    m->spot_in_front = spot.in_front;
    m->spot_visible = v->spot_present && in_image(v, spot);
    m->markers_in_view = 0;
    for (size_t i = 0; i < MARKER_COUNT; i++) {
        Pixel p = project(v, &r, vec3(v->marker_x[i], v->marker_y[i], v->marker_z[i]));
        m->marker_u[i] = p.u;
        m->marker_v[i] = p.v;
        m->markers_in_view += in_image(v, p);
    }
}

/* ---- frames ---- */

/* Exposure time of frame k, from the counter (never accumulated). */
static double frame_instant(const ModelInstance *inst, int64_t k) {
    return inst->d.start_time + (double)k / inst->d.v.frame_rate;
}

/* Ring slot of frame k; non-negative even for a damaged counter. */
static Measurement *ring_slot(ModelInternal *s, int64_t k) {
    return &s->frames[((k % FRAME_RING) + FRAME_RING) % FRAME_RING];
}

/* Takes the next frame: the noise-free frame `clean` at the next frame instant, plus its noise.
 * Visibility stays that of the noise-free spot; noise moves only a spot in front of the camera
 * (behind it, u = v = 0 stay). */
static void take_frame(ModelInstance *inst, const Measurement *clean) {
    ModelInternal *s = &inst->d.s;
    Measurement *m = ring_slot(s, s->frames_taken);
    double du, dv;
    *m = *clean;
    m->time = frame_instant(inst, s->frames_taken);
    draw_noise(inst, &du, &dv);
    if (m->spot_in_front) {
        m->spot_u += du;
        m->spot_v += dv;
    }
    s->frames_taken++;
}

/* The frame on the outputs: latency_frames before the newest, frame 0 until that many exist. */
static const Measurement *shown_frame(ModelInternal *s, fmi2Integer latency) {
    int64_t k = s->frames_taken - 1 - latency;
    return ring_slot(s, k < 0 ? 0 : k);
}

/* ---- hooks ---- */

/* The ring size and the noise kinds are C constants: check them here rather than trusting that
 * the maxima in variables.toml still agree with config.h. */
fmi2Status model_validate(ModelInstance *inst) {
    const Variables *v = &inst->d.v;
    if (v->latency_frames < 0 || v->latency_frames > MAX_LATENCY_FRAMES) {
        log_error(inst, "latency_frames must be in [0, %d] (MAX_LATENCY_FRAMES), got %d",
                  MAX_LATENCY_FRAMES, (int)v->latency_frames);
        return fmi2Error;
    }
    if (v->noise_type < NOISE_NONE || v->noise_type > NOISE_GAUSSIAN) {
        log_error(inst, "noise_type must be in [%d, %d] (none, uniform, Gaussian), got %d",
                  NOISE_NONE, NOISE_GAUSSIAN, (int)v->noise_type);
        return fmi2Error;
    }
    return fmi2OK;
}

/* Seeds the noise and takes frame 0 at the start time from the inputs set so far. */
void model_initialize(ModelInstance *inst) {
    ModelInternal *s = &inst->d.s;
    Measurement clean;
    memset(s, 0, sizeof(*s));
    seed_noise(s, inst->d.v.noise_seed);
    measure(&inst->d.v, &clean);
    take_frame(inst, &clean);
}

/* Frames come from the counter, not from sub-steps: one sub-step per doStep. */
fmi2Real model_max_internal_step(const ModelInstance *inst) {
    (void)inst;
    return 0.0;
}

/* Takes every frame k with d.time < t_k <= t_end, all from the inputs as set for this step; at
 * most MAX_FRAMES_PER_STEP of them, and never past frame INT_MAX. */
fmi2Status model_step(ModelInstance *inst, fmi2Real t_end) {
    ModelInternal *s = &inst->d.s;
    double rate = inst->d.v.frame_rate;
    double limit = t_end + FRAME_TIME_TOLERANCE / rate;
    if (frame_instant(inst, s->frames_taken) > limit) return fmi2OK;
    double last = (limit - inst->d.start_time) * rate;  /* about the newest frame's index */
    if (!(last < (double)INT_MAX - 1.0)) {
        log_error(inst, "fmi2DoStep: frame_count would pass %d before t = %.16g s at frame_rate "
                        "= %.16g Hz; use a lower frame_rate or a shorter experiment",
                  INT_MAX, t_end, rate);
        return fmi2Error;
    }
    double frames = floor(last) - (double)s->frames_taken + 1.0;
    if (!(frames <= MAX_FRAMES_PER_STEP)) {
        log_error(inst, "fmi2DoStep: the step from %.16g s to %.16g s takes %.16g frames at "
                        "frame_rate = %.16g Hz; at most %d allowed per doStep "
                        "(MAX_FRAMES_PER_STEP)", inst->d.time, t_end, frames, rate,
                  MAX_FRAMES_PER_STEP);
        return fmi2Error;
    }
    Measurement clean;
    measure(&inst->d.v, &clean);
    /* the count above is an estimate; the loop has its own bound, so that it always ends */
    for (long n = 0; frame_instant(inst, s->frames_taken) <= limit; n++) {
        if (n >= MAX_FRAMES_PER_STEP + 2L || s->frames_taken >= INT_MAX) {
            log_error(inst, "fmi2DoStep: the step from %.16g s to %.16g s takes more than %d "
                            "frames at frame_rate = %.16g Hz (MAX_FRAMES_PER_STEP), or passes "
                            "frame %d", inst->d.time, t_end, MAX_FRAMES_PER_STEP, rate, INT_MAX);
            return fmi2Error;
        }
        take_frame(inst, &clean);
    }
    return fmi2OK;
}

/* Copies the frame shown to the outputs; nothing else changes them. (In initialization mode the
 * core calls model_initialize before each get, so frame 0 follows the inputs as they are set.) */
void model_calculate_outputs(ModelInstance *inst) {
    Variables *v = &inst->d.v;
    const Measurement *m = shown_frame(&inst->d.s, v->latency_frames);
    v->spot_u = m->spot_u;
    v->spot_v = m->spot_v;
    v->spot_visible = m->spot_visible;
    v->frame_time = m->time;
    v->markers_in_view = m->markers_in_view;
    memcpy(v->marker_u, m->marker_u, sizeof(v->marker_u));
    memcpy(v->marker_v, m->marker_v, sizeof(v->marker_v));
    v->frame_count = (fmi2Integer)inst->d.s.frames_taken;
}

/* ---- FMU state ---- */

static int finite_frame(const Measurement *m) {
    if (!isfinite(m->time) || !isfinite(m->spot_u) || !isfinite(m->spot_v)) return 0;
    if (!(m->spot_in_front == fmi2True || m->spot_in_front == fmi2False)) return 0;
    if (!(m->spot_visible == fmi2True || m->spot_visible == fmi2False)) return 0;
    if (!(m->markers_in_view >= 0 && m->markers_in_view <= MARKER_COUNT)) return 0;
    for (size_t i = 0; i < MARKER_COUNT; i++)
        if (!isfinite(m->marker_u[i]) || !isfinite(m->marker_v[i])) return 0;
    return 1;
}

fmi2Status model_check_state(ModelInstance *inst, const char *function) {
    ModelInternal *s = &inst->d.s;
    int64_t k = s->frames_taken;
    if (!(k >= 0 && k <= INT_MAX)) {
        log_error(inst, "%s: damaged state: the frame counter must be in [0, %d], got %lld",
                  function, INT_MAX, (long long)k);
        return fmi2Error;
    }
    if (inst->d.state & STATES_INITIALIZED) {
        /* the frames taken are exactly those up to the time, as model_step takes them */
        double limit = inst->d.time + FRAME_TIME_TOLERANCE / inst->d.v.frame_rate;
        if (!(k >= 1 && frame_instant(inst, k - 1) <= limit && frame_instant(inst, k) > limit)) {
            log_error(inst, "%s: damaged state: %lld frames taken by t = %.16g s disagree with "
                            "frame_rate = %.16g Hz from the start time %.16g s", function,
                      (long long)k, inst->d.time, inst->d.v.frame_rate, inst->d.start_time);
            return fmi2Error;
        }
    }
    for (int slot = 0; slot < FRAME_RING; slot++) {
        if (!finite_frame(&s->frames[slot])) {
            log_error(inst, "%s: damaged state: frame slot %d must hold finite pixels, flags "
                            "fmi2True or fmi2False and markers_in_view in [0, %d]", function,
                      slot, MARKER_COUNT);
            return fmi2Error;
        }
    }
    return fmi2OK;
}
