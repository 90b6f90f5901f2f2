/* g1runtime.runtime._kernel: the numeric steps of a control tick in C, one call each.
 *
 * Each function repeats, element by element, the numpy operations of the lean hot path
 * (hot_path.py, plausibility.py): same operands, same order, float32 values widened to double
 * exactly as numpy promotes them, numpy's NaN-propagating maximum/minimum, and no fused
 * multiply-add (built with -ffp-contract=off), so the results are equal to the bit
 * (tests/test_native.py). What it saves is the ~40 numpy dispatches these steps cost per tick.
 */
#include "g1_buffers.h"
#include <math.h>
#include <stdint.h>

/* joints_plausible(q, dq, tau, q_mid, q_half, dq_max) -> bool
 * |q - mid| <= half, |dq| <= dq_max, tau finite, for every joint (NaN fails every test).
 * q, dq, tau: float32 (n,) (strided views); the bounds: float64 (n,). */
static PyObject *k_joints_plausible(PyObject *self, PyObject *const *args, Py_ssize_t nargs) {
    if (nargs != 6) return PyErr_Format(PyExc_TypeError, "joints_plausible takes 6 arguments, got %zd", nargs);
    Vec v[6] = {{.held = 0}};
    PyObject *result = NULL;
    if (g1_vec(args[0], 'f', -1, 0, "q", &v[0]) < 0) goto done;
    Py_ssize_t n = v[0].n;
    if (g1_vec(args[1], 'f', n, 0, "dq", &v[1]) < 0 || g1_vec(args[2], 'f', n, 0, "tau", &v[2]) < 0 ||
        g1_vec(args[3], 'd', n, 0, "q_mid", &v[3]) < 0 || g1_vec(args[4], 'd', n, 0, "q_half", &v[4]) < 0 ||
        g1_vec(args[5], 'd', n, 0, "dq_max", &v[5]) < 0)
        goto done;
    int ok = 1;
    for (Py_ssize_t i = 0; i < n && ok; i++) {
        double q = G1_AT(v[0], float, i), dq = G1_AT(v[1], float, i);
        float tau = G1_AT(v[2], float, i);
        ok = fabs(q - G1_AT(v[3], double, i)) <= G1_AT(v[4], double, i) && fabs(dq) <= G1_AT(v[5], double, i) &&
             isfinite(tau);
    }
    result = PyBool_FromLong(ok);
done:
    g1_release(v, 6);
    return result;
}

/* clamp(pending, q, previous, reach, max_step, lower, upper, target) -> (n_limit, n_effort, n_step)
 * The safety clamps in their order (safety.clamp_targets):
 *   effort  = min(max(pending, q - reach), q + reach)        the motor can hold it
 *   stepped = min(max(effort, prev - step), prev + step)      no jump between ticks
 *   target  = min(max(stepped, lower), upper)                 inside the joint range, last
 * q: float32 (n,); the rest float64 (n,); target is written (it may not alias the inputs). */
static PyObject *k_clamp(PyObject *self, PyObject *const *args, Py_ssize_t nargs) {
    if (nargs != 8) return PyErr_Format(PyExc_TypeError, "clamp takes 8 arguments, got %zd", nargs);
    static const char *names[8] = {"pending", "q", "previous", "reach", "max_step", "lower", "upper", "target"};
    Vec v[8] = {{.held = 0}};
    PyObject *result = NULL;
    if (g1_vec(args[0], 'd', -1, 0, names[0], &v[0]) < 0) goto done;
    Py_ssize_t n = v[0].n;
    for (int a = 1; a < 8; a++)
        if (g1_vec(args[a], a == 1 ? 'f' : 'd', n, a == 7, names[a], &v[a]) < 0) goto done;
    for (int a = 0; a < 7; a++)
        if (v[a].base == v[7].base) {
            PyErr_Format(PyExc_ValueError, "clamp: target must not alias %s", names[a]);
            goto done;
        }
    Py_ssize_t n_limit = 0, n_effort = 0, n_step = 0;
    for (Py_ssize_t i = 0; i < n; i++) {
        double pending = G1_AT(v[0], double, i), q = G1_AT(v[1], float, i), prev = G1_AT(v[2], double, i);
        double reach = G1_AT(v[3], double, i), step = G1_AT(v[4], double, i);
        double effort = g1_min(g1_max(pending, q - reach), q + reach);
        n_effort += effort != pending;
        double stepped = g1_min(g1_max(effort, prev - step), prev + step);
        n_step += stepped != effort;
        double target = g1_min(g1_max(stepped, G1_AT(v[5], double, i)), G1_AT(v[6], double, i));
        n_limit += target != stepped;
        G1_AT(v[7], double, i) = target;
    }
    result = Py_BuildValue("(nnn)", n_limit, n_effort, n_step);
done:
    g1_release(v, 8);
    return result;
}

/* policy_targets(pending, default_q_motor, default_policy, action_scale, blend, action, joint_index)
 * pending = default_q_motor; pending[joint_index[k]] = default_policy[k] + (action_scale[k]*blend)*action[k]
 * (PolicySpec.motor_targets in place). action: float32 (m,); joint_index: int64 (m,), each < n. */
static PyObject *k_policy_targets(PyObject *self, PyObject *const *args, Py_ssize_t nargs) {
    if (nargs != 7) return PyErr_Format(PyExc_TypeError, "policy_targets takes 7 arguments, got %zd", nargs);
    double blend = PyFloat_AsDouble(args[4]);
    if (blend == -1.0 && PyErr_Occurred()) return NULL;
    Vec v[6] = {{.held = 0}};
    PyObject *result = NULL;
    if (g1_vec(args[0], 'd', -1, 1, "pending", &v[0]) < 0 || g1_vec(args[1], 'd', v[0].n, 0, "default_q_motor", &v[1]) < 0 ||
        g1_vec(args[2], 'd', -1, 0, "default_policy", &v[2]) < 0)
        goto done;
    Py_ssize_t n = v[0].n, m = v[2].n;
    if (g1_vec(args[3], 'd', m, 0, "action_scale", &v[3]) < 0 || g1_vec(args[5], 'f', m, 0, "action", &v[4]) < 0 ||
        g1_vec(args[6], 'q', m, 0, "joint_index", &v[5]) < 0)
        goto done;
    for (Py_ssize_t k = 0; k < m; k++) {
        int64_t j = G1_AT(v[5], int64_t, k);
        if (j < 0 || j >= n) {
            PyErr_Format(PyExc_IndexError, "joint_index[%zd] = %lld outside 0..%zd", k, (long long)j, n - 1);
            goto done;
        }
    }
    for (Py_ssize_t i = 0; i < n; i++) G1_AT(v[0], double, i) = G1_AT(v[1], double, i);
    for (Py_ssize_t k = 0; k < m; k++) {
        double delta = G1_AT(v[3], double, k) * blend;
        delta = delta * (double)G1_AT(v[4], float, k);
        delta = G1_AT(v[2], double, k) + delta;
        G1_AT(v[0], double, G1_AT(v[5], int64_t, k)) = delta;
    }
    result = Py_NewRef(Py_None);
done:
    g1_release(v, 6);
    return result;
}

/* peak_abs(a) -> float: max |a[i]| of a float32 (n,) array, NaN if any element is NaN (so one
 * math.isfinite on the result checks the whole array), 0.0 for an empty one. */
static PyObject *k_peak_abs(PyObject *self, PyObject *const *args, Py_ssize_t nargs) {
    if (nargs != 1) return PyErr_Format(PyExc_TypeError, "peak_abs takes 1 argument, got %zd", nargs);
    Vec v[1] = {{.held = 0}};
    if (g1_vec(args[0], 'f', -1, 0, "a", &v[0]) < 0) {
        g1_release(v, 1);
        return NULL;
    }
    double peak = 0.0;
    for (Py_ssize_t i = 0; i < v[0].n; i++) {
        double x = fabs((double)G1_AT(v[0], float, i));
        if (x != x) { peak = x; break; }
        if (x > peak) peak = x;
    }
    g1_release(v, 1);
    return PyFloat_FromDouble(peak);
}

static PyMethodDef methods[] = {
    {"peak_abs", (PyCFunction)(void (*)(void))k_peak_abs, METH_FASTCALL, "peak_abs(a) -> float: max |a|, NaN if any is NaN"},
    {"joints_plausible", (PyCFunction)(void (*)(void))k_joints_plausible, METH_FASTCALL,
     "joints_plausible(q, dq, tau, q_mid, q_half, dq_max) -> bool"},
    {"clamp", (PyCFunction)(void (*)(void))k_clamp, METH_FASTCALL,
     "clamp(pending, q, previous, reach, max_step, lower, upper, target) -> (n_limit, n_effort, n_step)"},
    {"policy_targets", (PyCFunction)(void (*)(void))k_policy_targets, METH_FASTCALL,
     "policy_targets(pending, default_q_motor, default_policy, action_scale, blend, action, joint_index)"},
    {NULL, NULL, 0, NULL},
};

static struct PyModuleDef module = {PyModuleDef_HEAD_INIT, "_kernel", "Numeric steps of a control tick.", -1, methods};

PyMODINIT_FUNC PyInit__kernel(void) { return PyModule_Create(&module); }
