/*
 * Fast scanner for the MOTION block of a BVH file.
 *
 * scan(data, channels, columns, axes) -> (values, rows, quats, error, line, where, peak)
 *
 *   data     bytes-like: the text after the "Frame Time:" line
 *   channels values per frame line
 *   columns  int32 (J x 3) bytes: per joint, the value columns of its rotation channels, -1 = none
 *   axes     int32 (J x 3) bytes: per joint, the axes (0 X, 1 Y, 2 Z) of its intrinsic rotation order
 *
 *   values   float64 (F x channels) as bytes
 *   rows     int32 (F): for each frame, the 0-based line index of its line within `data`
 *   quats    float64 (F x J x 4) as bytes: (w, x, y, z) of each joint's rotation, from the angles in
 *            degrees ("ZXY" is Rz * Rx * Ry)
 *   error    0 ok; 1 line `line` holds `where` values instead of `channels`; 2 the token at byte
 *            offset `where` (on line `line`) is not a number
 *   peak     the largest absolute value, NaN when any value is NaN
 *
 * Blank lines are skipped. Decimal numbers with at most 19 significant digits and an exponent within
 * +-22 are converted exactly (correctly rounded) without strtod; everything else (nan, inf, long
 * mantissas) goes through strtod, and a token strtod does not consume entirely is an error. Large
 * inputs are split at line boundaries and scanned on up to four threads, each writing straight into
 * the output at its own row offset.
 */
#define PY_SSIZE_T_CLEAN
#include <Python.h>
#include <math.h>
#include <pthread.h>
#include <stdint.h>
#include <stdlib.h>
#include <string.h>
#include <unistd.h>

static const double POW10[23] = {
    1e0,  1e1,  1e2,  1e3,  1e4,  1e5,  1e6,  1e7,  1e8,  1e9,  1e10, 1e11,
    1e12, 1e13, 1e14, 1e15, 1e16, 1e17, 1e18, 1e19, 1e20, 1e21, 1e22};


/* Character classes: 1 = whitespace other than newline, 2 = newline. */
static unsigned char CLASS[256];

static void init_classes(void) {
    CLASS[' '] = CLASS['\t'] = CLASS['\r'] = CLASS['\v'] = CLASS['\f'] = 1;
    CLASS['\n'] = 2;
}

/* The slow path for one token [s, e): strtod on a terminated copy; it must consume all of it.
 * Handles what parse_number leaves (nan, inf, long mantissas, large exponents). 0 on success. */
static int parse_token(const char *s, const char *e, double *out) {
    char buffer[128];
    size_t n = (size_t)(e - s);
    if (n == 0 || n >= sizeof(buffer)) return 1;
    memcpy(buffer, s, n);
    buffer[n] = '\0';
    char *end = NULL;
    double v = strtod(buffer, &end);
    if (end != buffer + n) return 1;
    *out = v;
    return 0;
}

typedef struct {
    const char *begin, *end;     /* starts at a line start; ends after a newline, or at the end */
    Py_ssize_t channels, joints;
    const int32_t *columns, *axes;
    double *values;              /* room for `bound` rows, inside the shared output */
    int32_t *rows;
    double *quats;
    Py_ssize_t bound;            /* newlines in the chunk, + 1: no more rows than that */
    Py_ssize_t nrows, lines;
    double peak;                 /* largest |value| seen; NaN when a value is NaN */
    int error;
    Py_ssize_t error_line, where;
} Chunk;

static void quaternions(const double *row, const Chunk *k, double *out) {
    const double half_rad = 3.14159265358979323846 / 360.0;
    for (Py_ssize_t j = 0; j < k->joints; j++) {
        double w = 1.0, x = 0.0, y = 0.0, z = 0.0;
        for (int i = 0; i < 3; i++) {
            int32_t col = k->columns[3 * j + i];
            if (col < 0 || row[col] == 0.0) continue; /* a zero angle is the identity: exact */
            double h = row[col] * half_rad;
            double c = cos(h), s = sin(h);
            double nw, nx, ny, nz;
            switch (k->axes[3 * j + i]) {
            case 0: nw = w * c - x * s; nx = x * c + w * s; ny = y * c + z * s; nz = z * c - y * s; break;
            case 1: nw = w * c - y * s; nx = x * c - z * s; ny = y * c + w * s; nz = z * c + x * s; break;
            default: nw = w * c - z * s; nx = x * c + y * s; ny = y * c - x * s; nz = z * c + w * s; break;
            }
            w = nw; x = nx; y = ny; z = nz;
        }
        out[4 * j] = w; out[4 * j + 1] = x; out[4 * j + 2] = y; out[4 * j + 3] = z;
    }
}

/* Parse the number starting at *pp, which ends at whitespace or `end`, in one pass: the common
 * decimal case never looks at a byte twice. Moves *pp past the token. Returns 0 on success. */
static inline int parse_number(const char **pp, const char *end, double *out) {
    const char *s = *pp, *p = s;
    int negative = 0;
    if (*p == '-') { negative = 1; p++; }
    else if (*p == '+') p++;
    uint64_t mantissa = 0;
    int digits = 0, exp10 = 0, any = 0, exact = 1;
    while (p < end && (unsigned)(*p - '0') < 10) {
        unsigned d = (unsigned)(*p - '0');
        any = 1;
        if (digits < 19) { if (mantissa || d) { mantissa = mantissa * 10 + d; digits++; } }
        else { exp10++; if (d) exact = 0; }
        p++;
    }
    if (p < end && *p == '.') {
        p++;
        while (p < end && (unsigned)(*p - '0') < 10) {
            unsigned d = (unsigned)(*p - '0');
            any = 1;
            if (digits < 19) { if (mantissa || d) { mantissa = mantissa * 10 + d; digits++; } exp10--; }
            else if (d) exact = 0;
            p++;
        }
    }
    if (any && p < end && (*p == 'e' || *p == 'E')) {
        const char *q = p + 1;
        int eneg = 0, evalue = 0, edigits = 0;
        if (q < end && (*q == '-' || *q == '+')) { eneg = (*q == '-'); q++; }
        while (q < end && (unsigned)(*q - '0') < 10) {
            if (evalue < 100000) evalue = evalue * 10 + (*q - '0');
            edigits++;
            q++;
        }
        if (edigits) { exp10 += eneg ? -evalue : evalue; p = q; }
    }
    if (any && exact && (p == end || CLASS[(unsigned char)*p]) && mantissa < ((uint64_t)1 << 53) &&
        exp10 >= -22 && exp10 <= 22) {
        double v = (double)mantissa;
        v = exp10 < 0 ? v / POW10[-exp10] : v * POW10[exp10];
        *out = negative ? -v : v;
        *pp = p;
        return 0;
    }
    /* Anything else (nan, inf, long mantissas, junk): find the token's end and ask strtod. */
    while (p < end && !CLASS[(unsigned char)*p]) p++;
    *pp = p;
    return parse_token(s, p, out);
}

static void scan_chunk(Chunk *k) {
    const char *p = k->begin, *end = k->end;
    const Py_ssize_t channels = k->channels;
    Py_ssize_t line = 0, on_line = 0, nrows = 0;
    double *row = k->values;
    double peak = 0.0;
    while (p < end) {
        unsigned char cls = CLASS[(unsigned char)*p];
        if (cls == 2) {
            if (on_line) {
                if (on_line != channels) { k->error = 1; k->error_line = line; k->where = on_line; goto out; }
                k->rows[nrows] = (int32_t)line;
                quaternions(row, k, k->quats + 4 * k->joints * nrows);
                nrows++;
                row += channels;
                on_line = 0;
            }
            line++;
            p++;
            continue;
        }
        if (cls) { p++; continue; }
        if (on_line >= channels) {
            Py_ssize_t count = on_line;
            while (p < end && *p != '\n') {
                while (p < end && CLASS[(unsigned char)*p] == 1) p++;
                if (p < end && *p != '\n') { count++; while (p < end && !CLASS[(unsigned char)*p]) p++; }
            }
            k->error = 1; k->error_line = line; k->where = count;
            goto out;
        }
        const char *s = p;
        if (parse_number(&p, end, &row[on_line])) {
            k->error = 2; k->error_line = line; k->where = (Py_ssize_t)(s - k->begin);
            goto out;
        }
        {
            double a = fabs(row[on_line]);
            if (!(a <= peak)) peak = (a != a || peak != peak) ? NAN : a; /* NaN sticks */
        }
        on_line++;
    }
    if (on_line) {
        if (on_line != channels) { k->error = 1; k->error_line = line; k->where = on_line; goto out; }
        k->rows[nrows] = (int32_t)line;
        quaternions(row, k, k->quats + 4 * k->joints * nrows);
        nrows++;
    }
out:
    k->nrows = nrows;
    k->lines = line;
    k->peak = peak;
}

static void *scan_thread(void *arg) { scan_chunk((Chunk *)arg); return NULL; }

static Py_ssize_t count_newlines(const char *p, const char *end) {
    Py_ssize_t n = 0;
    while ((p = memchr(p, '\n', (size_t)(end - p))) != NULL) { n++; p++; }
    return n;
}

#define MAX_CHUNKS 4

static PyObject *scan(PyObject *self, PyObject *args) {
    Py_buffer view, cview, aview;
    Py_ssize_t channels;
    if (!PyArg_ParseTuple(args, "y*ny*y*", &view, &channels, &cview, &aview)) return NULL;
    PyObject *values_bytes = NULL, *rows_bytes = NULL, *quats_bytes = NULL, *result = NULL;
    Py_ssize_t joints = cview.len / (Py_ssize_t)(3 * sizeof(int32_t));
    if (channels <= 0 || joints <= 0 || aview.len != cview.len || cview.len % (Py_ssize_t)(3 * sizeof(int32_t))) {
        PyErr_SetString(PyExc_ValueError, "expected a positive channel count and J x 3 int32 columns and axes");
        goto done;
    }
    const int32_t *columns = (const int32_t *)cview.buf, *axes = (const int32_t *)aview.buf;
    for (Py_ssize_t i = 0; i < 3 * joints; i++) {
        if (columns[i] < -1 || columns[i] >= channels || axes[i] < 0 || axes[i] > 2) {
            PyErr_SetString(PyExc_ValueError, "rotation column or axis out of range");
            goto done;
        }
    }
    const char *data = (const char *)view.buf;
    const Py_ssize_t size = view.len;
    int nchunks = 1;
    if (size > (1 << 18)) {
        long cpus = sysconf(_SC_NPROCESSORS_ONLN);
        nchunks = cpus < 1 ? 1 : (cpus > MAX_CHUNKS ? MAX_CHUNKS : (int)cpus);
    }
    Chunk chunks[MAX_CHUNKS];
    memset(chunks, 0, sizeof(chunks));
    const char *start = data;
    Py_ssize_t total_bound = 0;
    for (int i = 0; i < nchunks; i++) {
        const char *stop = (i == nchunks - 1) ? data + size : data + (size * (i + 1)) / nchunks;
        if (stop < start) stop = start;
        while (stop < data + size && stop > start && stop[-1] != '\n') stop++;
        chunks[i].begin = start;
        chunks[i].end = stop;
        chunks[i].bound = count_newlines(start, stop) + 1;
        total_bound += chunks[i].bound;
        start = stop;
    }
    values_bytes = PyBytes_FromStringAndSize(NULL, total_bound * channels * (Py_ssize_t)sizeof(double));
    rows_bytes = PyBytes_FromStringAndSize(NULL, total_bound * (Py_ssize_t)sizeof(int32_t));
    quats_bytes = PyBytes_FromStringAndSize(NULL, total_bound * joints * 4 * (Py_ssize_t)sizeof(double));
    if (!values_bytes || !rows_bytes || !quats_bytes) goto done;
    double *values = (double *)PyBytes_AS_STRING(values_bytes);
    int32_t *rows = (int32_t *)PyBytes_AS_STRING(rows_bytes);
    double *quats = (double *)PyBytes_AS_STRING(quats_bytes);
    Py_ssize_t offset = 0;
    for (int i = 0; i < nchunks; i++) {
        chunks[i].channels = channels;
        chunks[i].joints = joints;
        chunks[i].columns = columns;
        chunks[i].axes = axes;
        chunks[i].values = values + offset * channels;
        chunks[i].rows = rows + offset;
        chunks[i].quats = quats + offset * joints * 4;
        offset += chunks[i].bound;
    }

    Py_BEGIN_ALLOW_THREADS
    pthread_t threads[MAX_CHUNKS];
    int started[MAX_CHUNKS] = {0};
    pthread_attr_t attr;
    pthread_attr_init(&attr);
    pthread_attr_setstacksize(&attr, 1 << 16); /* the scanner needs almost no stack */
    for (int i = 1; i < nchunks; i++) started[i] = pthread_create(&threads[i], &attr, scan_thread, &chunks[i]) == 0;
    pthread_attr_destroy(&attr);
    scan_chunk(&chunks[0]);
    for (int i = 1; i < nchunks; i++) {
        if (started[i]) pthread_join(threads[i], NULL);
        else scan_chunk(&chunks[i]);
    }
    Py_END_ALLOW_THREADS

    int error = 0;
    Py_ssize_t error_line = 0, where = 0, line_base = 0, nrows = 0;
    double peak = 0.0;
    for (int i = 0; i < nchunks; i++) {
        Chunk *k = &chunks[i];
        if (!(k->peak <= peak)) peak = (k->peak != k->peak || peak != peak) ? NAN : k->peak;
        if (k->error) {
            error = k->error;
            error_line = line_base + k->error_line;
            where = error == 2 ? (k->begin - data) + k->where : k->where;
            break;
        }
        /* Close the gap that blank lines left, and make row numbers absolute. */
        if (k->values != values + nrows * channels) {
            memmove(values + nrows * channels, k->values, (size_t)(k->nrows * channels) * sizeof(double));
            memmove(quats + nrows * joints * 4, k->quats, (size_t)(k->nrows * joints * 4) * sizeof(double));
            memmove(rows + nrows, k->rows, (size_t)k->nrows * sizeof(int32_t));
        }
        if (line_base)
            for (Py_ssize_t r = 0; r < k->nrows; r++) rows[nrows + r] += (int32_t)line_base;
        nrows += k->nrows;
        line_base += k->lines;
    }
    if (error) nrows = 0;
    if (_PyBytes_Resize(&values_bytes, nrows * channels * (Py_ssize_t)sizeof(double)) < 0 ||
        _PyBytes_Resize(&rows_bytes, nrows * (Py_ssize_t)sizeof(int32_t)) < 0 ||
        _PyBytes_Resize(&quats_bytes, nrows * joints * 4 * (Py_ssize_t)sizeof(double)) < 0)
        goto done;
    result = Py_BuildValue("(NNNinnd)", values_bytes, rows_bytes, quats_bytes, error, error_line, where, peak);
    values_bytes = rows_bytes = quats_bytes = NULL;
done:
    Py_XDECREF(values_bytes);
    Py_XDECREF(rows_bytes);
    Py_XDECREF(quats_bytes);
    PyBuffer_Release(&view);
    PyBuffer_Release(&cview);
    PyBuffer_Release(&aview);
    return result;
}

static PyMethodDef methods[] = {
    {"scan", scan, METH_VARARGS, "scan(data, channels, columns, axes) -> (values, rows, quats, error, line, where, peak)"},
    {NULL, NULL, 0, NULL},
};

static struct PyModuleDef module = {PyModuleDef_HEAD_INIT, "_bvhscan", "Fast BVH MOTION block scanner.", -1, methods};

PyMODINIT_FUNC PyInit__bvhscan(void) {
    init_classes();
    return PyModule_Create(&module);
}
