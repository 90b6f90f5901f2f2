/* Buffer-protocol helpers shared by the native kernels (firmware_msgs._wire, g1runtime.runtime._kernel).
 *
 * Every kernel takes numpy arrays (or bytes) through the buffer protocol, checks item format,
 * dimensions and length once per call, and then reads or writes elements through the strides it
 * was given, so a strided view (a field of a structured C image) is used in place, never copied.
 * A wrong argument raises TypeError/ValueError naming it; nothing is written before all checks pass.
 */
#ifndef G1_BUFFERS_H
#define G1_BUFFERS_H

#define PY_SSIZE_T_CLEAN
#include <Python.h>
#include <string.h>

typedef struct {
    Py_buffer view;
    char *base;
    Py_ssize_t n;      /* elements along the (only) dimension */
    Py_ssize_t stride; /* bytes */
    int held;
} Vec;

/* The item format without byte-order prefix ('<', '=', '@'): numpy reports "<f" for a field. */
static inline char g1_item(const Py_buffer *v) {
    const char *f = v->format ? v->format : "B";
    while (*f == '<' || *f == '=' || *f == '@') f++;
    return f[0] != '\0' && f[1] == '\0' ? f[0] : '?';
}

/* Acquire `obj` as a 1-D vector of item `kind` ('d' float64, 'f' float32, 'q' int64, 'B' uint8)
 * with `n` elements (n < 0: any length). Returns 0, or -1 with an exception set. */
static inline int g1_vec(PyObject *obj, char kind, Py_ssize_t n, int writable, const char *name, Vec *out) {
    out->held = 0;
    int flags = PyBUF_STRIDES | PyBUF_FORMAT | (writable ? PyBUF_WRITABLE : 0);
    if (PyObject_GetBuffer(obj, &out->view, flags) < 0) {
        PyErr_Format(PyExc_TypeError, "%s: expected a%s buffer of '%c' items", name, writable ? " writable" : "", kind);
        return -1;
    }
    out->held = 1;
    char item = g1_item(&out->view);
    if (kind == 'q' && item == 'l' && out->view.itemsize == 8) item = 'q';
    if (out->view.ndim != 1 || item != kind) {
        PyErr_Format(PyExc_TypeError, "%s: expected a 1-D array of '%c', got %d-D of '%s'", name, kind,
                     out->view.ndim, out->view.format ? out->view.format : "B");
        return -1;
    }
    out->base = (char *)out->view.buf;
    out->n = out->view.shape[0];
    out->stride = out->view.strides[0];
    if (n >= 0 && out->n != n) {
        PyErr_Format(PyExc_ValueError, "%s: expected %zd elements, got %zd", name, n, out->n);
        return -1;
    }
    return 0;
}

static inline void g1_release(Vec *vecs, int count) {
    for (int i = 0; i < count; i++) {
        if (vecs[i].held) PyBuffer_Release(&vecs[i].view);
        vecs[i].held = 0;
    }
}

#define G1_AT(vec, type, i) (*(type *)((vec).base + (i) * (vec).stride))

/* numpy's maximum/minimum on doubles: NaN propagates, otherwise the larger/smaller, and the second
 * operand on a tie (so max(-0.0, +0.0) is +0.0, as numpy's SIMD loops give; tests/test_native.py). */
static inline double g1_max(double a, double b) { return (a > b || a != a) ? a : b; }
static inline double g1_min(double a, double b) { return (a < b || a != a) ? a : b; }

#endif
