/* DeformableTarget: a sphere cap, plane or saddle with a pose in the world that deforms over time;
 * intersects the beam with it and places the path markers on it.
 * Equations, frames and units: README.md beside this file. */
#include "fmu_instance.h"
#include "vec3.h"

#define TWO_PI 6.283185307179586

/* The surface at one instant, in the target frame T, and the pose of T in the world W. */
typedef struct {
    Shape shape;
    double radius;      /* footprint radius R (m) */
    double height;      /* H (m): cap apex height, saddle rim height, 0 for the plane */
    double sphere;      /* cap: sphere radius rs = (R^2 + H^2) / (2H) (m) */
    double curvature;   /* saddle: k = H / R^2 (1/m), so that z = k (x^2 - y^2) */
    Mat3 rotation;      /* p_W = rotation p_T + center */
    Vec3 center;
} Geometry;

/* ---- the surface at time t ---- */

/* Weight of the deformed shape: 0 at t = 0, 1 at half the period, (1 - cos) / 2 in between. */
static double deformation_weight(const Variables *v, double t) {
    double period = v->deformation_period;
    if (period <= 0.0) return 0.0;
    double phase = TWO_PI * t / period;
    if (fabs(t / period) <= 0x1p52 && isfinite(phase)) return 0.5 * (1.0 - cos(phase));
    /* past 2^52 periods (or for a denormal period) the phase has no digits left and may
     * overflow: take it from the remainder instead, so that the weight stays finite */
    return 0.5 * (1.0 - cos(TWO_PI * (fmod(t, period) / period)));
}

static Geometry current_geometry(const ModelInstance *inst) {
    const Variables *v = &inst->d.v;
    double w = deformation_weight(v, inst->d.time);
    Geometry g;
    g.shape = (Shape)v->shape;
    g.radius = 0.5 * (v->diameter + (v->deformed_diameter - v->diameter) * w);
    g.height = v->height + (v->deformed_height - v->height) * w;
    /* a cap without height (only reachable in the error state) degenerates to the plane */
    if (g.shape == SHAPE_PLANE || (g.shape == SHAPE_SPHERE_CAP && !(g.height > 0.0))) {
        g.shape = SHAPE_PLANE;
        g.height = 0.0;
    }
    g.sphere = g.shape == SHAPE_SPHERE_CAP
                   ? (g.radius * g.radius + g.height * g.height) / (2.0 * g.height) : 0.0;
    g.curvature = g.shape == SHAPE_SADDLE ? g.height / (g.radius * g.radius) : 0.0;
    g.rotation = mat3_from_rotation_vector(vec3(v->rotation_x, v->rotation_y, v->rotation_z));
    g.center = vec3(v->center_x, v->center_y, v->center_z);
    return g;
}

/* Height z = f(x, y) of the surface over the footprint (T). */
static double surface_height(const Geometry *g, double x, double y) {
    if (g->shape == SHAPE_SADDLE) return g->curvature * (x * x - y * y);
    if (g->shape == SHAPE_PLANE) return 0.0;
    /* cap: H - rs + sqrt(rs^2 - r^2), rewritten without the cancellation of a flat cap's huge rs */
    double r2 = x * x + y * y, rs = g->sphere;
    return g->height - r2 / (rs + sqrt(fmax(rs * rs - r2, 0.0)));
}

/* Unit outward normal (toward T's +z side) at a point p of the surface (T). */
static Vec3 surface_normal(const Geometry *g, Vec3 p) {
    if (g->shape == SHAPE_SADDLE)
        return vec3_unit(vec3(-2.0 * g->curvature * p.x, 2.0 * g->curvature * p.y, 1.0));
    if (g->shape == SHAPE_PLANE) return vec3(0.0, 0.0, 1.0);
    /* from the sphere's centre (0, 0, H - rs); z - H + rs >= 0 on the cap */
    return vec3_unit(vec3(p.x, p.y, (p.z - g->height) + g->sphere));
}

/* Is p (T) on the part of the surface that exists: the cap's z >= 0, else the footprint disk? */
static int on_valid_part(const Geometry *g, Vec3 p) {
    if (g->shape == SHAPE_SPHERE_CAP) return p.z >= 0.0;
    return p.x * p.x + p.y * p.y <= g->radius * g->radius;
}

/* ---- ray intersection ---- */

/* Real roots of a s^2 + b s + c = 0, ascending; returns their number (a = 0: linear). The stable
 * form q = -(b + sign(b) sqrt(b^2 - 4ac)) / 2, roots q/a and c/q, keeps the small root accurate
 * when a is tiny (a nearly flat saddle along the beam, a far-off sphere). */
static int solve_quadratic(double a, double b, double c, double roots[2]) {
    if (a == 0.0) {
        if (b == 0.0) return 0;
        roots[0] = -c / b;
        return 1;
    }
    double disc = b * b - 4.0 * a * c;
    if (!(disc >= 0.0)) return 0;
    double q = -0.5 * (b + copysign(sqrt(disc), b));
    if (q == 0.0) {  /* b = 0 and c = 0: double root at 0 */
        roots[0] = 0.0;
        return 1;
    }
    double r1 = q / a, r2 = c / q;
    roots[0] = fmin(r1, r2);
    roots[1] = fmax(r1, r2);
    return 2;
}

/* Coefficients of the surface equation along o + s d (T, |d| = 1) as a quadratic in s. */
static void ray_quadratic(const Geometry *g, Vec3 o, Vec3 d, double coef[3]) {
    if (g->shape == SHAPE_SADDLE) {
        double k = g->curvature;
        coef[0] = k * (d.x * d.x - d.y * d.y);
        coef[1] = 2.0 * k * (o.x * d.x - o.y * d.y) - d.z;
        coef[2] = k * (o.x * o.x - o.y * o.y) - o.z;
    } else if (g->shape == SHAPE_PLANE) {
        coef[0] = 0.0;
        coef[1] = d.z;
        coef[2] = o.z;
    } else {
        /* |o + s d - (0, 0, H - rs)|^2 = rs^2 with o taken from the apex, so that rs^2 cancels
         * exactly: s^2 + 2 (d.o' + rs d_z) s + |o'|^2 + 2 rs o'_z = 0, o' = o - (0, 0, H) */
        Vec3 oa = vec3(o.x, o.y, o.z - g->height);
        coef[0] = 1.0;
        coef[1] = 2.0 * (vec3_dot(d, oa) + g->sphere * d.z);
        coef[2] = vec3_dot(oa, oa) + 2.0 * g->sphere * oa.z;
    }
}

/* Smallest s > 0 at which o + s d (T, |d| = 1) meets the valid part; 0 if none. */
static int intersect(const Geometry *g, Vec3 o, Vec3 d, double *s) {
    double coef[3], roots[2];
    ray_quadratic(g, o, d, coef);
    int n = solve_quadratic(coef[0], coef[1], coef[2], roots);
    for (int k = 0; k < n; k++) {
        double r = roots[k];
        if (r > 0.0 && isfinite(r) && on_valid_part(g, vec3_add(o, vec3_scale(d, r)))) {
            *s = r;
            return 1;
        }
    }
    return 0;
}

/* dir / |dir|, scaled first so that neither tiny nor huge components under- or overflow;
 * returns 0 for the zero vector (no beam). */
static int unit_direction(Vec3 dir, Vec3 *unit) {
    double m = fmax(fabs(dir.x), fmax(fabs(dir.y), fabs(dir.z)));
    if (!(m > 0.0)) return 0;
    *unit = vec3_unit(vec3_scale(dir, 1.0 / m));
    return 1;
}

static int finite3(Vec3 p) { return isfinite(p.x) && isfinite(p.y) && isfinite(p.z); }

static void set_spot(Variables *v, fmi2Boolean hit, Vec3 spot, Vec3 normal) {
    v->spot_hit = hit;
    v->spot_x = spot.x;
    v->spot_y = spot.y;
    v->spot_z = spot.z;
    v->normal_x = normal.x;
    v->normal_y = normal.y;
    v->normal_z = normal.z;
}

static void update_spot(ModelInstance *inst, const Geometry *g) {
    Variables *v = &inst->d.v;
    Vec3 origin = vec3(v->beam_origin_x, v->beam_origin_y, v->beam_origin_z);
    Vec3 d;
    int beam = unit_direction(vec3(v->beam_dir_x, v->beam_dir_y, v->beam_dir_z), &d);
    double s;
    if (beam) {
        Vec3 o_t = mat3_apply_transposed(&g->rotation, vec3_sub(origin, g->center));
        Vec3 d_t = mat3_apply_transposed(&g->rotation, d);
        if (intersect(g, o_t, d_t, &s)) {
            Vec3 spot = vec3_add(origin, vec3_scale(d, s));
            Vec3 normal = mat3_apply(&g->rotation,
                                     surface_normal(g, vec3_add(o_t, vec3_scale(d_t, s))));
            if (finite3(spot) && finite3(normal)) {
                set_spot(v, fmi2True, spot, normal);
                return;
            }
        }
    }
    /* miss: the point of the beam (s >= 0) closest to the footprint centre, and T's +z */
    s = beam ? fmax(0.0, vec3_dot(vec3_sub(g->center, origin), d)) : 0.0;
    Vec3 spot = beam ? vec3_add(origin, vec3_scale(d, s)) : origin;
    set_spot(v, fmi2False, finite3(spot) ? spot : origin,
             mat3_apply(&g->rotation, vec3(0.0, 0.0, 1.0)));
}

/* Markers at (rho R cos phi, rho R sin phi, f) in T, so that they ride on the deformation. */
static void update_markers(ModelInstance *inst, const Geometry *g) {
    Variables *v = &inst->d.v;
    for (int i = 0; i < MARKER_COUNT; i++) {
        Vec3 p = vec3(0.0, 0.0, 0.0);
        if (i < v->marker_count) {
            double r = v->marker_rho[i] * g->radius;
            double x = r * cos(v->marker_phi[i]), y = r * sin(v->marker_phi[i]);
            p = vec3_add(mat3_apply(&g->rotation, vec3(x, y, surface_height(g, x, y))),
                         g->center);
        }
        v->marker_x[i] = p.x;
        v->marker_y[i] = p.y;
        v->marker_z[i] = p.z;
    }
}

/* ---- hooks ---- */

/* A cap needs 0 < height <= diameter / 2: flatter than a hemisphere, so that the part z >= 0 is
 * a graph over the footprint disk; and a finite sphere radius (a height so small that
 * (R^2 + H^2) / (2H) overflows leaves no geometry to compute). NaN fails every comparison. */
static fmi2Status check_cap(ModelInstance *inst, const char *height_name, double height,
                            const char *diameter_name, double diameter) {
    if (!(height > 0.0 && height <= 0.5 * diameter)) {
        log_error(inst, "%s must be in (0, %s/2 = %.16g] for the sphere cap (shape = 0), "
                        "got %.16g", height_name, diameter_name, 0.5 * diameter, height);
        return fmi2Error;
    }
    double r = 0.5 * diameter, sphere = (r * r + height * height) / (2.0 * height);
    if (!isfinite(sphere)) {
        log_error(inst, "%s = %.16g m is too small for the sphere cap (shape = 0) of %s %.16g m: "
                        "its sphere radius (R^2 + H^2) / (2H) overflows", height_name, height,
                  diameter_name, diameter);
        return fmi2Error;
    }
    return fmi2OK;
}

/* The comparisons are written so that NaN fails them (a NaN comparison is false). */
fmi2Status model_validate(ModelInstance *inst) {
    const Variables *v = &inst->d.v;
    if (!(v->marker_count >= 0 && v->marker_count <= MARKER_COUNT)) {
        log_error(inst, "marker_count must be in [0, %d] (the markers built into this FMU), "
                        "got %d", MARKER_COUNT, (int)v->marker_count);
        return fmi2Error;
    }
    Vec3 rotation = vec3(v->rotation_x, v->rotation_y, v->rotation_z);
    if (!isfinite(vec3_norm(rotation))) {
        log_error(inst, "rotation must be a rotation vector of finite length |rotation| (rad), "
                        "got (%.16g, %.16g, %.16g)", rotation.x, rotation.y, rotation.z);
        return fmi2Error;
    }
    if (v->shape != SHAPE_SPHERE_CAP) return fmi2OK;
    if (check_cap(inst, "height", v->height, "diameter", v->diameter) != fmi2OK)
        return fmi2Error;
    /* the deformed extreme matters only when the shape deforms; if both extremes are valid caps,
     * so is every shape in between (H - R is linear in the weight) */
    if (v->deformation_period > 0.0)
        return check_cap(inst, "deformed_height", v->deformed_height, "deformed_diameter",
                         v->deformed_diameter);
    return fmi2OK;
}

void model_initialize(ModelInstance *inst) {
    const Variables *v = &inst->d.v;
    static const char *names[] = {"sphere cap", "plane", "saddle", "unknown shape"};
    unsigned int shape = (unsigned int)v->shape <= SHAPE_SADDLE ? (unsigned int)v->shape : 3u;
    log_event(inst, "%s: diameter %.16g m, height %.16g m, deforming to %.16g m, %.16g m with "
                    "period %.16g s; %d markers", names[shape], v->diameter, v->height,
              v->deformed_diameter, v->deformed_height, v->deformation_period,
              (int)v->marker_count);
}

fmi2Real model_max_internal_step(const ModelInstance *inst) {
    (void)inst;
    return 0.0;  /* algebraic: one (empty) sub-step per doStep */
}

fmi2Status model_step(ModelInstance *inst, fmi2Real t_end) {
    (void)inst;
    (void)t_end;
    return fmi2OK;  /* no states; the core advances the time */
}

void model_calculate_outputs(ModelInstance *inst) {
    Geometry g = current_geometry(inst);
    Variables *v = &inst->d.v;
    v->diameter_now = 2.0 * g.radius;
    v->height_now = g.height;
    update_spot(inst, &g);
    update_markers(inst, &g);
}

/* Nothing but the time and the variables, which the core checks; no internal states. */
fmi2Status model_check_state(ModelInstance *inst, const char *function) {
    (void)inst;
    (void)function;
    return fmi2OK;
}
