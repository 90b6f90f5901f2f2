/* firmware_msgs._wire: the per-tick byte work of the codec in C (CRC, CDR <-> C-image gathers).
 *
 * Same results as the numpy/zlib code in codec.py and crc.py (tests/test_native.py compares them
 * on the SDK vectors and on random images); it exists because those cost ~15 interpreter-level
 * calls per message, and a control tick that wakes with cold caches pays for each of them.
 *
 * Unitree's CRC (crc.py): CRC-32/MPEG-2 (poly 0x04C11DB7, init 0xFFFFFFFF, no reflection, no final
 * XOR) over the C image read as little-endian uint32 words, each fed most significant byte first,
 * the last word (the crc field) left out.
 */
#include "g1_buffers.h"
#include <math.h>
#include <stdint.h>

/* Slice-by-4: T[k][b] is the register after byte b followed by k zero bytes, so one table lookup
 * per byte of a word replaces the byte-serial chain (a word is fed as one 32-bit value, MSB first). */
static uint32_t crc_table[4][256];

static void make_tables(void) {
    for (uint32_t b = 0; b < 256; b++) {
        uint32_t r = b << 24;
        for (int k = 0; k < 8; k++) r = (r & 0x80000000u) ? (r << 1) ^ 0x04C11DB7u : r << 1;
        crc_table[0][b] = r;
    }
    for (int k = 1; k < 4; k++)
        for (uint32_t b = 0; b < 256; b++) {
            uint32_t r = crc_table[k - 1][b];
            crc_table[k][b] = (r << 8) ^ crc_table[0][r >> 24];
        }
}

static uint32_t read_u32(const unsigned char *p) {
    return (uint32_t)p[0] | (uint32_t)p[1] << 8 | (uint32_t)p[2] << 16 | (uint32_t)p[3] << 24;
}

static uint32_t crc_words(const unsigned char *image, Py_ssize_t n_words) {
    uint32_t crc = 0xFFFFFFFFu;
    for (Py_ssize_t w = 0; w < n_words; w++) {
        uint32_t c = crc ^ read_u32(image + 4 * w);
        crc = crc_table[3][c >> 24] ^ crc_table[2][(c >> 16) & 0xFF] ^ crc_table[1][(c >> 8) & 0xFF] ^ crc_table[0][c & 0xFF];
    }
    return crc;
}

static int contiguous(PyObject *obj, int writable, const char *name, Py_buffer *view) {
    if (PyObject_GetBuffer(obj, view, writable ? PyBUF_WRITABLE : PyBUF_SIMPLE) < 0) {
        PyErr_Format(PyExc_TypeError, "%s: expected a contiguous%s byte buffer", name, writable ? " writable" : "");
        return -1;
    }
    return 0;
}

/* crc(image) -> int: the CRC of a C image (length a multiple of 4; the last word is the crc field). */
static PyObject *wire_crc(PyObject *self, PyObject *const *args, Py_ssize_t nargs) {
    if (nargs != 1) return PyErr_Format(PyExc_TypeError, "crc(image) takes 1 argument, got %zd", nargs);
    Py_buffer image;
    if (contiguous(args[0], 0, "image", &image) < 0) return NULL;
    PyObject *result = NULL;
    if (image.len < 4 || image.len % 4 != 0)
        PyErr_Format(PyExc_ValueError, "image: %zd bytes is not a whole number (>= 1) of uint32 words", image.len);
    else
        result = PyLong_FromUnsignedLong(crc_words(image.buf, image.len / 4 - 1));
    PyBuffer_Release(&image);
    return result;
}

/* Gather `index` (int64, every entry < len(src)) of `src` into `dst`. Returns -1 on a bad index. */
static int gather(const unsigned char *src, Py_ssize_t src_len, const Vec *index, unsigned char *dst) {
    for (Py_ssize_t i = 0; i < index->n; i++) {
        int64_t k = G1_AT(*index, int64_t, i);
        if (k < 0 || k >= src_len) {
            PyErr_Format(PyExc_IndexError, "gather index %lld outside 0..%zd", (long long)k, src_len - 1);
            return -1;
        }
        dst[i] = src[k];
    }
    return 0;
}

/* decode(data, c_from_cdr, image) -> bool: image[:] = data[c_from_cdr] (image may be longer:
 * its tail is left alone), then whether the carried CRC (the image's last word) matches. */
static PyObject *wire_decode(PyObject *self, PyObject *const *args, Py_ssize_t nargs) {
    if (nargs != 3) return PyErr_Format(PyExc_TypeError, "decode(data, c_from_cdr, image) takes 3 arguments");
    Py_buffer data, image;
    Vec index[1] = {{.held = 0}};
    if (contiguous(args[0], 0, "data", &data) < 0) return NULL;
    if (contiguous(args[2], 1, "image", &image) < 0) { PyBuffer_Release(&data); return NULL; }
    PyObject *result = NULL;
    if (g1_vec(args[1], 'q', -1, 0, "c_from_cdr", &index[0]) < 0) goto done;
    Py_ssize_t c_size = index[0].n;
    if (c_size < 4 || c_size % 4 != 0 || c_size > image.len) {
        PyErr_Format(PyExc_ValueError, "c_from_cdr: %zd entries for a %zd-byte image (need a multiple of 4 that fits)",
                     c_size, image.len);
        goto done;
    }
    if (gather(data.buf, data.len, &index[0], image.buf) < 0) goto done;
    const unsigned char *img = image.buf;
    result = PyBool_FromLong(crc_words(img, c_size / 4 - 1) == read_u32(img + c_size - 4));
done:
    g1_release(index, 1);
    PyBuffer_Release(&image);
    PyBuffer_Release(&data);
    return result;
}

/* encode(image, c_size, framed_from_c) -> bytes: the CRC written into word c_size/4 - 1 of the
 * image, then bytes(image[framed_from_c]). */
static PyObject *wire_encode(PyObject *self, PyObject *const *args, Py_ssize_t nargs) {
    if (nargs != 3) return PyErr_Format(PyExc_TypeError, "encode(image, c_size, framed_from_c) takes 3 arguments");
    Py_ssize_t c_size = PyLong_AsSsize_t(args[1]);
    if (c_size == -1 && PyErr_Occurred()) return NULL;
    Py_buffer image;
    Vec index[1] = {{.held = 0}};
    if (contiguous(args[0], 1, "image", &image) < 0) return NULL;
    PyObject *result = NULL;
    if (c_size < 4 || c_size % 4 != 0 || c_size > image.len) {
        PyErr_Format(PyExc_ValueError, "c_size %zd: need a multiple of 4 within the %zd-byte image", c_size, image.len);
        goto done;
    }
    if (g1_vec(args[2], 'q', -1, 0, "framed_from_c", &index[0]) < 0) goto done;
    unsigned char *img = image.buf;
    uint32_t crc = crc_words(img, c_size / 4 - 1);
    for (int k = 0; k < 4; k++) img[c_size - 4 + k] = (unsigned char)(crc >> (8 * k));
    result = PyBytes_FromStringAndSize(NULL, index[0].n);
    if (result == NULL) goto done;
    if (gather(img, image.len, &index[0], (unsigned char *)PyBytes_AS_STRING(result)) < 0) Py_CLEAR(result);
done:
    g1_release(index, 1);
    PyBuffer_Release(&image);
    return result;
}

/* finite_f32(image, offset, stride, count, width) -> bool: are the `width` float32 at
 * image[offset + i*stride + 4*j] (i < count, j < width) all finite? (LowCmd_'s motor floats.) */
static PyObject *wire_finite_f32(PyObject *self, PyObject *const *args, Py_ssize_t nargs) {
    if (nargs != 5) return PyErr_Format(PyExc_TypeError, "finite_f32(image, offset, stride, count, width) takes 5 arguments");
    Py_ssize_t k[4];
    for (int a = 0; a < 4; a++) {
        k[a] = PyLong_AsSsize_t(args[a + 1]);
        if (k[a] == -1 && PyErr_Occurred()) return NULL;
    }
    Py_ssize_t offset = k[0], stride = k[1], count = k[2], width = k[3];
    Py_buffer image;
    if (contiguous(args[0], 0, "image", &image) < 0) return NULL;
    PyObject *result = NULL;
    if (offset < 0 || stride < 4 * width || count < 1 || width < 1 || offset + (count - 1) * stride + 4 * width > image.len) {
        PyErr_Format(PyExc_ValueError, "finite_f32: offset %zd, stride %zd, %zd x %zd floats do not fit a %zd-byte image",
                     offset, stride, count, width, image.len);
    } else {
        int ok = 1;
        const char *base = (const char *)image.buf + offset;
        for (Py_ssize_t i = 0; i < count && ok; i++)
            for (Py_ssize_t j = 0; j < width; j++) {
                float v;
                memcpy(&v, base + i * stride + 4 * j, 4);
                if (!isfinite(v)) { ok = 0; break; }
            }
        result = PyBool_FromLong(ok);
    }
    PyBuffer_Release(&image);
    return result;
}

static PyMethodDef methods[] = {
    {"crc", (PyCFunction)(void (*)(void))wire_crc, METH_FASTCALL, "crc(image) -> int: Unitree's CRC of a C image."},
    {"decode", (PyCFunction)(void (*)(void))wire_decode, METH_FASTCALL,
     "decode(data, c_from_cdr, image) -> bool: gather CDR bytes into the C image; whether the CRC matches."},
    {"encode", (PyCFunction)(void (*)(void))wire_encode, METH_FASTCALL,
     "encode(image, c_size, framed_from_c) -> bytes: fill the CRC, gather the framed CDR bytes."},
    {"finite_f32", (PyCFunction)(void (*)(void))wire_finite_f32, METH_FASTCALL,
     "finite_f32(image, offset, stride, count, width) -> bool: all those float32 finite?"},
    {NULL, NULL, 0, NULL},
};

static struct PyModuleDef module = {PyModuleDef_HEAD_INIT, "_wire", "Per-tick byte work of the unitree_hg codec.", -1, methods};

PyMODINIT_FUNC PyInit__wire(void) {
    make_tables();
    return PyModule_Create(&module);
}
