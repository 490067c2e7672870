/* The learned-Jacobian control law of one camera frame (controllers/learned_jacobian.py
 * LearnedJacobianController.step), on the flat state of config.h. */
#ifndef LAW_H
#define LAW_H

#include <stddef.h>
#include "config.h"

/* One frame's observation (controllers/protocol.py Observation). */
typedef struct {
    double spot[2][2];                     /* per side: u, v (px) */
    int visible[2];
    const double (*markers[2])[2];         /* per side: marker_count points (px) */
    int marker_count;
    double angles[2];                      /* measured tilts (rad) */
} Observation;

/* The state of a freshly started controller (LearnedJacobianController.__init__). */
void law_reset(const Variables *v, ModelInternal *s);

/* Steps the law on one frame: updates the state and its command, diagnostics and counters.
 * Returns 0, or -1 with a message in `error` when the frame cannot be followed (a path of
 * fewer than 2 distinct points, or numbers that overflowed). */
int law_frame(const Variables *v, ModelInternal *s, ModelCache *cache, const Observation *obs,
              char *error, size_t error_size);

/* The current path curve of a side, rebuilt from ImageState.markers if the cache does not hold
 * it; NULL if the markers make no curve. */
const PathCurve *law_curve(const Variables *v, const ModelInternal *s, ModelCache *cache,
                           int side);

/* Cross-checks of the parameters beyond their ranges; writes why they are refused. */
int law_check_parameters(const Variables *v, char *error, size_t error_size);

#endif /* LAW_H */
