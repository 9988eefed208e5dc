/* The engine step's element-wise arithmetic in compiled loops: `pvfh_swarm.world._kernel`.
 *
 * Two functions, each the same IEEE double operations, in the same order, as the numpy code it
 * stands in for (world/geometry.py `Geometry._paths` after its matrix product, world/coverage.py
 * `CoverageGrid.mark_segments`), so the results are the same bits: built with floating-point
 * contraction off (no fused multiply-add) and without fast-math. numpy's element-wise `maximum(a, b)`
 * and `minimum(a, b)` give `b` when the two are equal (so the sign of a zero follows `b`) and
 * propagate a NaN; MAX and MIN below do the same. (numpy's own `minimum.reduce` over a contiguous
 * row may pick either zero of a +0/-0 tie; no output depends on that sign: s_min is used only
 * through max(s_min, 0) and s_min + a tolerance.)
 *
 * The module uses only the buffer protocol (no numpy headers): arrays come in as C-contiguous
 * buffers of float64 (or of bool), their kind and size checked here. Optional: where it does
 * not build, the numpy code runs (world/kernel.py).
 */
#define PY_SSIZE_T_CLEAN
#include <Python.h>
#include <math.h>
#include <string.h>

#define MAX(a, b) (((a) > (b) || isnan(a)) ? (a) : (b))
#define MIN(a, b) (((a) < (b) || isnan(a)) ? (a) : (b))

static const double DEN_FLOOR = 1e-290;
static const double END_SLACK = 1.0 + 1e-9;

typedef struct {
    Py_buffer view;
    int held;
} Buf;

static void release(Buf *bufs, int n) {
    for (int i = 0; i < n; i++) {
        if (bufs[i].held) {
            PyBuffer_Release(&bufs[i].view);
            bufs[i].held = 0;
        }
    }
}

/* Whether a buffer's struct format is `kind` ('d' a double, '?' a bool), native order and size. */
static int is_kind(const Py_buffer *view, char kind) {
    const char *f = view->format;
    if (f != NULL && (f[0] == '@' || f[0] == '=')) {
        f++;
    }
    return f != NULL && f[0] == kind && f[1] == '\0';
}

/* Take `obj`'s buffer as C-contiguous items of `kind` (writable if asked); its item count in `count`,
 * which must equal `expect` unless `expect` is negative. */
static int take(PyObject *obj, Buf *buf, char kind, Py_ssize_t expect, int writable, const char *name,
                Py_ssize_t *count) {
    int flags = PyBUF_C_CONTIGUOUS | PyBUF_FORMAT | (writable ? PyBUF_WRITABLE : 0);
    if (PyObject_GetBuffer(obj, &buf->view, flags) < 0) {
        return -1;
    }
    buf->held = 1;
    if (!is_kind(&buf->view, kind) || buf->view.itemsize != (kind == 'd' ? 8 : 1)) {
        PyErr_Format(PyExc_ValueError, "%s: an array of %s expected", name, kind == 'd' ? "float64" : "bool");
        return -1;
    }
    Py_ssize_t items = buf->view.len / buf->view.itemsize;
    if (expect >= 0 && items != expect) {
        PyErr_Format(PyExc_ValueError, "%s: %zd items expected, got %zd", name, expect, items);
        return -1;
    }
    if (count != NULL) {
        *count = items;
    }
    return 0;
}

/* The most robots and surfaces a call takes: the sizes below stay far from overflow. */
#define MAX_ITEMS ((Py_ssize_t)1 << 24)

PyDoc_STRVAR(paths_doc,
"paths(forms, feat, dist, n_surfaces, n_edges, margin, s_all, s_min, s_hit, hit, end)\n\n"
"Geometry._paths after its matrix product. forms: (13, S, N) doubles, overwritten (block 4 of\n"
"the circles); feat: (9, N) doubles; dist: (N,). Writes s_all (S, N), s_min (N,), s_hit (N,),\n"
"hit (N,) booleans and end (2, N).");

static PyObject *paths(PyObject *self, PyObject *args) {
    (void)self;
    PyObject *o[9];
    Py_ssize_t ns, ne;
    double margin;
    if (!PyArg_ParseTuple(args, "OOOnndOOOOO", &o[0], &o[1], &o[2], &ns, &ne, &margin, &o[3], &o[4], &o[5], &o[6],
                          &o[7])) {
        return NULL;
    }
    Buf b[8];
    memset(b, 0, sizeof b);
    Py_ssize_t n = -1;
    PyObject *out = NULL;
    if (ns < 1 || ns > MAX_ITEMS || ne < 0 || ne > ns) {
        PyErr_SetString(PyExc_ValueError, "paths: 0 <= n_edges <= n_surfaces and 1 <= n_surfaces <= 2**24 expected");
        goto done;
    }
    if (take(o[2], &b[2], 'd', -1, 0, "dist", &n) < 0) {
        goto done;
    }
    if (n > MAX_ITEMS) {
        PyErr_SetString(PyExc_ValueError, "paths: at most 2**24 robots");
        goto done;
    }
    if (take(o[0], &b[0], 'd', 13 * ns * n, 1, "forms", NULL) < 0 || take(o[1], &b[1], 'd', 9 * n, 0, "feat", NULL) < 0 ||
        take(o[3], &b[3], 'd', ns * n, 1, "s_all", NULL) < 0 || take(o[4], &b[4], 'd', n, 1, "s_min", NULL) < 0 ||
        take(o[5], &b[5], 'd', n, 1, "s_hit", NULL) < 0 || take(o[6], &b[6], '?', n, 1, "hit", NULL) < 0 ||
        take(o[7], &b[7], 'd', 2 * n, 1, "end", NULL) < 0) {
        goto done;
    }
    double *f = b[0].view.buf;
    const double *feat = b[1].view.buf, *dist = b[2].view.buf;
    double *s_all = b[3].view.buf, *s_min = b[4].view.buf, *s_hit = b[5].view.buf, *end = b[7].view.buf;
    unsigned char *hit = b[6].view.buf;
    const Py_ssize_t block = ns * n; /* forms[k, s, i] = f[k * block + s * n + i] */
    Py_BEGIN_ALLOW_THREADS
    /* Circles: the numerator's block 4 becomes f6 - sqrt(max(f4 * f5, 0)). */
    for (Py_ssize_t j = ne * n; j < block; j++) {
        double disc = f[4 * block + j] * f[5 * block + j];
        disc = MAX(disc, 0.0);
        f[4 * block + j] = f[6 * block + j] - sqrt(disc);
    }
    for (Py_ssize_t j = 0; j < block; j++) {
        double den = fabs(f[7 * block + j]);
        den = MAX(den, DEN_FLOOR);
        double s = f[4 * block + j] / den;
        double front = f[j];
        for (int k = 1; k < 4; k++) {
            front = MIN(front, f[k * block + j]);
        }
        if (front <= 0.0) {
            s = INFINITY;
        }
        double touch = f[8 * block + j];
        for (int k = 9; k < 13; k++) {
            touch = MIN(touch, f[k * block + j]);
        }
        if (touch > 0.0) {
            s = 0.0;
        }
        s_all[j] = s;
    }
    for (Py_ssize_t i = 0; i < n; i++) {
        double m = s_all[i];
        for (Py_ssize_t s = 1; s < ns; s++) {
            m = MIN(m, s_all[s * n + i]);
        }
        s_min[i] = m;
        double h = MAX(m, 0.0);
        double d = dist[i];
        int is_hit = h < d * END_SLACK;
        h = MIN(h, d);
        s_hit[i] = h;
        hit[i] = (unsigned char)is_hit;
        double travel = h - margin;
        travel = MAX(travel, 0.0);
        if (!is_hit) {
            travel = d;
        }
        double ex = travel * feat[3 * n + i];
        double ey = travel * feat[4 * n + i];
        end[i] = ex + feat[1 * n + i];
        end[n + i] = ey + feat[2 * n + i];
    }
    Py_END_ALLOW_THREADS
    out = Py_None;
    Py_INCREF(out);
done:
    release(b, 8);
    return out;
}

PyDoc_STRVAR(cover_doc,
"cover(open, side, nx, ny, centre, x0, y0, x1, y1, cell, radius, r2) -> int\n\n"
"CoverageGrid.mark_segments: clear every open cell of the (side, side) flat byte grid `open`\n"
"(rows and columns below ny and nx) whose centre passes the exact test against a segment\n"
"x0,y0 -> x1,y1 (doubles, one each per segment). centre: (side,) cell centres along an axis.\n"
"Returns the number of cells it cleared.");

static PyObject *cover(PyObject *self, PyObject *args) {
    (void)self;
    PyObject *o[6];
    Py_ssize_t side, nx, ny;
    double cell, radius, r2;
    if (!PyArg_ParseTuple(args, "OnnnOOOOOddd", &o[0], &side, &nx, &ny, &o[1], &o[2], &o[3], &o[4], &o[5], &cell,
                          &radius, &r2)) {
        return NULL;
    }
    Buf b[6];
    memset(b, 0, sizeof b);
    PyObject *out = NULL;
    Py_ssize_t cleared = 0;
    Py_ssize_t n = -1;
    if (side < 1 || side > 3037000499 || nx < 1 || ny < 1 || nx > side || ny > side || !(cell > 0.0) ||
        !(radius >= 0.0)) { /* side * side below 2**63 */
        PyErr_SetString(PyExc_ValueError, "cover: 1 <= nx, ny <= side and cell > 0, radius >= 0 expected");
        goto done;
    }
    if (take(o[2], &b[2], 'd', -1, 0, "x0", &n) < 0 || take(o[0], &b[0], '?', side * side, 1, "open", NULL) < 0 ||
        take(o[1], &b[1], 'd', side, 0, "centre", NULL) < 0 || take(o[3], &b[3], 'd', n, 0, "y0", NULL) < 0 ||
        take(o[4], &b[4], 'd', n, 0, "x1", NULL) < 0 || take(o[5], &b[5], 'd', n, 0, "y1", NULL) < 0) {
        goto done;
    }
    unsigned char *open = b[0].view.buf;
    const double *centre = b[1].view.buf, *x0 = b[2].view.buf, *y0 = b[3].view.buf, *x1 = b[4].view.buf,
                 *y1 = b[5].view.buf;
    for (Py_ssize_t k = 0; k < n; k++) {
        if (isnan(x0[k]) || isnan(y0[k]) || isnan(x1[k]) || isnan(y1[k])) {
            PyErr_Format(PyExc_ValueError, "cover: segment %zd has an end that is not a number", k);
            goto done; /* as the numpy code refuses it (it cannot size the segment's window) */
        }
    }
    Py_BEGIN_ALLOW_THREADS
    for (Py_ssize_t k = 0; k < n; k++) {
        const double ax = x0[k], ay = y0[k];
        const double sx = x1[k] - ax, sy = y1[k] - ay;
        double len2 = sx * sx;
        len2 = len2 + sy * sy;
        if (len2 == 0.0) {
            len2 = 1.0; /* a point: t = 0 / 1 */
        }
        /* The cells whose centres lie within the radius of the segment's bounding box, and one more
         * each way: centre c = (i + 0.5) cell, so i = c / cell - 0.5. Only a superset matters (the
         * exact test decides), so this window is wider than the numpy code's. */
        double lo_x = (MIN(ax, x1[k]) - radius) / cell - 1.5, hi_x = (MAX(ax, x1[k]) + radius) / cell + 0.5;
        double lo_y = (MIN(ay, y1[k]) - radius) / cell - 1.5, hi_y = (MAX(ay, y1[k]) + radius) / cell + 0.5;
        if (!(hi_x >= 0.0 && hi_y >= 0.0 && lo_x < (double)nx && lo_y < (double)ny)) {
            continue; /* off the grid */
        }
        Py_ssize_t i0 = lo_x > 0.0 ? (Py_ssize_t)lo_x : 0, j0 = lo_y > 0.0 ? (Py_ssize_t)lo_y : 0;
        Py_ssize_t i1 = hi_x < (double)(nx - 1) ? (Py_ssize_t)hi_x + 1 : nx - 1;
        Py_ssize_t j1 = hi_y < (double)(ny - 1) ? (Py_ssize_t)hi_y + 1 : ny - 1;
        for (Py_ssize_t j = j0; j <= j1; j++) {
            unsigned char *row = open + j * side;
            const double dy = centre[j] - ay;
            for (Py_ssize_t i = i0; i <= i1; i++) {
                if (!row[i]) {
                    continue;
                }
                double dx = centre[i] - ax;
                double t = dx * sx;
                t = t + dy * sy;
                t = t / len2;
                t = MAX(t, 0.0);
                t = MIN(t, 1.0);
                double ex = dx - t * sx, ey = dy - t * sy;
                ex = ex * ex;
                ey = ey * ey;
                if (ex + ey <= r2) {
                    row[i] = 0;
                    cleared++;
                }
            }
        }
    }
    Py_END_ALLOW_THREADS
    out = PyLong_FromSsize_t(cleared);
done:
    release(b, 6);
    return out;
}

static PyMethodDef methods[] = {
    {"paths", paths, METH_VARARGS, paths_doc},
    {"cover", cover, METH_VARARGS, cover_doc},
    {NULL, NULL, 0, NULL},
};

static struct PyModuleDef module = {
    PyModuleDef_HEAD_INIT,
    .m_name = "_kernel",
    .m_doc = "The engine step's element-wise loops (see world/kernel.py).",
    .m_size = -1,
    .m_methods = methods,
};

PyMODINIT_FUNC PyInit__kernel(void) { return PyModule_Create(&module); }
