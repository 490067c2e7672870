/* MirrorS334: PI S-334 tip/tilt mirror on an E-727 in closed loop, and its reflection optics.
 * Equations and units: README.md beside this file. */
#include <float.h>
#include <string.h>
#include "fmu_instance.h"
#include "vec3.h"

#define TWO_PI 6.283185307179586

/* ---- servo discretization ---- */

/* Exponential of a 4x4 matrix (scaling and squaring with a Taylor series; |A| stays small). */
static void expm4(double a[4][4], double out[4][4]) {
    double norm = 0.0;
    for (int i = 0; i < 4; i++) {
        double row = 0.0;
        for (int j = 0; j < 4; j++) row += fabs(a[i][j]);
        norm = fmax(norm, row);
    }
    int squarings = 0;
    while (norm > 0.25 && squarings < 60) { norm *= 0.5; squarings++; }
    double scale = ldexp(1.0, -squarings), term[4][4], next[4][4];
    for (int i = 0; i < 4; i++)
        for (int j = 0; j < 4; j++) {
            out[i][j] = i == j ? 1.0 : 0.0;
            term[i][j] = out[i][j];
        }
    for (int k = 1; k <= 16; k++) {
        for (int i = 0; i < 4; i++)
            for (int j = 0; j < 4; j++) {
                double s = 0.0;
                for (int m = 0; m < 4; m++) s += term[i][m] * a[m][j] * scale;
                next[i][j] = s / k;
            }
        for (int i = 0; i < 4; i++)
            for (int j = 0; j < 4; j++) { term[i][j] = next[i][j]; out[i][j] += next[i][j]; }
    }
    for (int q = 0; q < squarings; q++) {
        for (int i = 0; i < 4; i++)
            for (int j = 0; j < 4; j++) {
                double s = 0.0;
                for (int m = 0; m < 4; m++) s += out[i][m] * out[m][j];
                next[i][j] = s;
            }
        memcpy(out, next, sizeof(next));
    }
}

/* Transition over dt of y'' = wn^2 (u - y) - 2 zeta wn y' with u ramping linearly (FOH),
 * in the scaled states [y, y'/wn, u, u'/wn] so that the matrix stays well conditioned. */
static void update_discretization(ModelInstance *inst, double dt) {
    ModelInternal *s = &inst->d.s;
    if (s->cached_dt == dt) return;
    double tau = TWO_PI * inst->d.v.natural_frequency * dt, zeta = inst->d.v.damping;
    double a[4][4] = {{0, tau, 0, 0}, {-tau, -2 * zeta * tau, tau, 0}, {0, 0, 0, tau}, {0, 0, 0, 0}};
    double phi[4][4];
    expm4(a, phi);
    memcpy(s->transition[0], phi[0], sizeof(s->transition[0]));
    memcpy(s->transition[1], phi[1], sizeof(s->transition[1]));
    s->cached_dt = dt;
}

/* ---- commands and the delay line ---- */

static void push_command(ModelInstance *inst) {
    ModelInternal *s = &inst->d.s;
    const Variables *v = &inst->d.v;
    CommandSample *last = &s->commands[s->head];
    if (s->filled > 0 && last->target[0] == v->target_a && last->target[1] == v->target_b &&
        last->velocity[0] == v->velocity_a && last->velocity[1] == v->velocity_b)
        return;
    if (s->filled > 0) s->head = (s->head + 1) % DELAY_CAPACITY;
    if (s->filled == DELAY_CAPACITY) s->wrapped = fmi2True;
    else s->filled++;
    CommandSample *c = &s->commands[s->head];
    c->time = inst->d.time;
    c->target[0] = v->target_a;
    c->target[1] = v->target_b;
    c->velocity[0] = v->velocity_a;
    c->velocity[1] = v->velocity_b;
}

/* The command in force at time t (inputs are held between communication points). */
static const CommandSample *command_at(ModelInstance *inst, double t) {
    ModelInternal *s = &inst->d.s;
    for (int k = 0; k < s->filled; k++) {
        const CommandSample *c = &s->commands[(s->head - k + DELAY_CAPACITY) % DELAY_CAPACITY];
        if (c->time <= t + 1e-15) return c;
    }
    if (s->wrapped) {
        log_error(inst, "fmi2DoStep: delay = %.16g s spans more than %d command changes; "
                        "use a shorter delay or change MOV/VEL less often", inst->d.v.delay,
                  DELAY_CAPACITY);
        return NULL;
    }
    return &s->commands[(s->head - s->filled + 1 + DELAY_CAPACITY) % DELAY_CAPACITY];
}

static double clamp(double x, double lo, double hi) { return x < lo ? lo : x > hi ? hi : x; }

/* ---- hooks ---- */

static Vec3 rest_normal(const Variables *v) {
    Mat3 r = mat3_from_rotation_vector(vec3(v->mirror_rx, v->mirror_ry, v->mirror_rz));
    return mat3_apply(&r, vec3(0, 0, 1));
}

/* The comparisons are written so that NaN fails them (a NaN comparison is false). */
fmi2Status model_validate(ModelInstance *inst) {
    const Variables *v = &inst->d.v;
    Vec3 laser = vec3(v->laser_dir_x, v->laser_dir_y, v->laser_dir_z);
    double length = vec3_norm(laser);
    if (!(length >= 1e-12 && isfinite(length))) {
        log_error(inst, "laser_dir must be a non-zero vector of finite length (|laser_dir| in "
                        "[1e-12, %.16g]), got (%.16g, %.16g, %.16g)", DBL_MAX, laser.x, laser.y,
                  laser.z);
        return fmi2Error;
    }
    Vec3 rotation = vec3(v->mirror_rx, v->mirror_ry, v->mirror_rz);
    if (!isfinite(vec3_norm(rotation))) {
        log_error(inst, "mirror_r must be a rotation vector of finite length |mirror_r| (rad), "
                        "got (%.16g, %.16g, %.16g)", rotation.x, rotation.y, rotation.z);
        return fmi2Error;
    }
    double incidence = vec3_dot(vec3_unit(laser), rest_normal(v));
    if (!(incidence <= -1e-6)) {
        log_error(inst, "laser_dir must hit the reflective side of the mirror "
                        "(laser_dir . rest normal < 0), got %.16g", incidence);
        return fmi2Error;
    }
    return fmi2OK;
}

void model_initialize(ModelInstance *inst) {
    ModelInternal *s = &inst->d.s;
    const Variables *v = &inst->d.v;
    double lim = v->travel_limit;
    memset(s, 0, sizeof(*s));
    s->tilt[0] = s->setpoint[0] = clamp(v->target_a, -lim, lim);
    s->tilt[1] = s->setpoint[1] = clamp(v->target_b, -lim, lim);
    s->cached_dt = -1.0;
    push_command(inst);
}

/* An ideal mirror without delay follows the slewed set-point exactly: one sub-step per doStep
 * gives the same tilts (the inputs are held over the step); otherwise the internal step. */
fmi2Real model_max_internal_step(const ModelInstance *inst) {
    const Variables *v = &inst->d.v;
    return v->ideal && v->delay == 0.0 ? 0.0 : v->internal_step;
}

/* Moves one axis' set-point toward its target at the commanded slew rate. */
static double slew(double setpoint, double target, double velocity, double dt) {
    if (velocity <= 0.0) return target;
    return setpoint + clamp(target - setpoint, -velocity * dt, velocity * dt);
}

static void step_axis(ModelInstance *inst, int axis, double target, double velocity, double dt) {
    ModelInternal *s = &inst->d.s;
    double lim = inst->d.v.travel_limit, wn = TWO_PI * inst->d.v.natural_frequency;
    double old = s->setpoint[axis];
    double next = slew(old, clamp(target, -lim, lim), velocity, dt);
    s->setpoint[axis] = next;
    if (inst->d.v.ideal) {
        s->tilt_rate[axis] = (next - s->tilt[axis]) / dt;
        s->tilt[axis] = next;
        return;
    }
    /* a slewed set-point ramps over the sub-step; an unlimited one steps at its start */
    double u0 = velocity > 0.0 ? old : next, w = (next - u0) / dt / wn;
    double x[4] = {s->tilt[axis], s->tilt_rate[axis] / wn, u0, w};
    double y = 0.0, yd = 0.0;
    for (int j = 0; j < 4; j++) {
        y += s->transition[0][j] * x[j];
        yd += s->transition[1][j] * x[j];
    }
    if (!(fabs(y) <= lim)) { y = copysign(lim, y); yd = 0.0; }  /* end of travel (NaN too) */
    s->tilt[axis] = y;
    s->tilt_rate[axis] = yd * wn;
}

fmi2Status model_step(ModelInstance *inst, fmi2Real t_end) {
    double dt = t_end - inst->d.time;
    push_command(inst);
    const CommandSample *c = command_at(inst, inst->d.time - inst->d.v.delay);
    if (!c) return fmi2Error;
    update_discretization(inst, dt);
    for (int axis = 0; axis < 2; axis++) step_axis(inst, axis, c->target[axis], c->velocity[axis], dt);
    return fmi2OK;
}

/* x rounded to a multiple of resolution; a resolution below x's own precision (x / resolution
 * past 2^52, or overflowing for a denormal resolution) leaves x as it is. */
static double quantize(double x, double resolution) {
    if (!(resolution > 0.0)) return x;
    double steps = x / resolution;
    return fabs(steps) <= 0x1p52 ? resolution * nearbyint(steps) : x;
}

/* Beam reflected about the mirror normal tilted by (a, b) about the mirror frame's x and y. */
static Vec3 reflected_beam(const Variables *v, double a, double b) {
    Mat3 r = mat3_from_rotation_vector(vec3(v->mirror_rx, v->mirror_ry, v->mirror_rz));
    Vec3 normal = mat3_apply(&r, vec3(sin(b), -sin(a) * cos(b), cos(a) * cos(b)));
    Vec3 d = vec3_unit(vec3(v->laser_dir_x, v->laser_dir_y, v->laser_dir_z));
    return vec3_unit(vec3_sub(d, vec3_scale(normal, 2.0 * vec3_dot(d, normal))));
}

void model_calculate_outputs(ModelInstance *inst) {
    Variables *v = &inst->d.v;
    const ModelInternal *s = &inst->d.s;
    double c = v->cross_coupling, lim = v->travel_limit;
    v->angle_a = quantize(s->tilt[0] + c * s->tilt[1], v->resolution);
    v->angle_b = quantize(s->tilt[1] + c * s->tilt[0], v->resolution);
    Vec3 beam = reflected_beam(v, v->angle_a, v->angle_b);
    v->beam_origin_x = v->pivot_x;
    v->beam_origin_y = v->pivot_y;
    v->beam_origin_z = v->pivot_z;
    v->beam_dir_x = beam.x;
    v->beam_dir_y = beam.y;
    v->beam_dir_z = beam.z;
    double ta = clamp(v->target_a, -lim, lim), tb = clamp(v->target_b, -lim, lim);
    v->saturated = ta != v->target_a || tb != v->target_b;
    v->on_target = fabs(v->angle_a - ta) <= v->on_target_tolerance &&
                   fabs(v->angle_b - tb) <= v->on_target_tolerance;
}

/* ---- FMU state ---- */

/* The largest travel_limit the variable table allows (a bound on tilts in any phase). */
static double travel_limit_max(void) {
    for (size_t k = 0; k < VARIABLE_COUNT; k++)
        if (VARIABLE_TABLE[k].vr == vr_travel_limit) return VARIABLE_TABLE[k].max;
    return 0.0;
}

static int finite_array(const double *x, int n) {
    for (int k = 0; k < n; k++)
        if (!isfinite(x[k])) return 0;
    return 1;
}

fmi2Status model_check_state(ModelInstance *inst, const char *function) {
    ModelInternal *s = &inst->d.s;
    int initialized = (inst->d.state & STATES_INITIALIZED) != 0;
    if (!(s->head >= 0 && s->head < DELAY_CAPACITY && s->filled >= 0 &&
          s->filled <= DELAY_CAPACITY && (s->wrapped == fmi2False ||
                                          (s->wrapped == fmi2True &&
                                           s->filled == DELAY_CAPACITY)) &&
          (s->filled >= 1 || !initialized))) {
        log_error(inst, "%s: damaged state: the command ring needs head in [0, %d), filled in "
                        "[%d, %d] and wrapped only when full, got head = %d, filled = %d, "
                        "wrapped = %d", function, DELAY_CAPACITY, initialized ? 1 : 0,
                  DELAY_CAPACITY, s->head, s->filled, (int)s->wrapped);
        return fmi2Error;
    }
    double newer = inst->d.time;
    for (int k = 0; k < s->filled; k++) {
        const CommandSample *c = &s->commands[(s->head - k + DELAY_CAPACITY) % DELAY_CAPACITY];
        if (!(c->time <= newer) || !isfinite(c->time) || !finite_array(c->target, 2) ||
            !finite_array(c->velocity, 2)) {
            log_error(inst, "%s: damaged state: command %d back (of %d) must hold finite values "
                            "at a time <= %.16g s, got time %.16g s, targets (%.16g, %.16g), "
                            "velocities (%.16g, %.16g)", function, k, s->filled, newer, c->time,
                      c->target[0], c->target[1], c->velocity[0], c->velocity[1]);
            return fmi2Error;
        }
        newer = c->time;
    }
    /* a tilt or set-point may pass the limit by rounding in the slew, never by more */
    double lim = (initialized ? inst->d.v.travel_limit : travel_limit_max()) * (1.0 + 1e-9);
    for (int axis = 0; axis < 2; axis++) {
        if (!(fabs(s->tilt[axis]) <= lim && fabs(s->setpoint[axis]) <= lim &&
              isfinite(s->tilt_rate[axis]))) {
            log_error(inst, "%s: damaged state: axis %c needs |tilt| and |set-point| <= %.16g "
                            "rad and a finite tilt rate, got tilt %.16g rad, set-point %.16g rad, "
                            "rate %.16g rad/s", function, 'A' + axis, lim, s->tilt[axis],
                      s->setpoint[axis], s->tilt_rate[axis]);
            return fmi2Error;
        }
    }
    s->cached_dt = -1.0;  /* the discretization is rebuilt for the next step, not trusted */
    return fmi2OK;
}
