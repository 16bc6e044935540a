/* wamqp_entry: a RobotState loaded into the tick's state buffer and the generated tick
 * run, in one CPython call (wamqp/control/native_entry.py builds and binds it).
 *
 * Python's own loading (Controller._load_state: an attribute read, a type and a shape
 * test and a slice assignment per field) and the ctypes call after it were a third of
 * the planar tick. Here each field is read with one attribute lookup and copied with
 * one memcpy; the tick is called through its function pointer.
 *
 * Only the plain case is taken: every array an aligned, native-endian, C-contiguous
 * float64 ndarray of exactly the expected shape, or None where the field is optional,
 * and a finite float stamp. Anything else returns LOAD_SLOW (-1) before the tick runs,
 * and the caller loads the state in Python, which converts or explains. Finiteness of
 * the values is the tick's own test (its report's state_sum), as in Python.
 *
 * After a tick that returned 0 and whose report passes the controller's acceptance test
 * (its sum, report[total], finite: every entry finite; report[violation] <= tol), the
 * memory the tick wrote is committed: memory_next copied into memory, as
 * Controller.step does otherwise. A tick not accepted leaves memory as it was.
 *
 * The generated code's solver memory is a static pool: the GIL is held throughout, so
 * two threads never run it at once.
 */
#define PY_SSIZE_T_CLEAN
#include <Python.h>
#define NPY_NO_DEPRECATED_API NPY_1_7_API_VERSION
#include <numpy/arrayobject.h>
#include <math.h>
#include <string.h>

#define LOAD_SLOW (-1)
#define MAX_FIELDS 8

/* CasADi's generated signature (casadi_int = long long int, casadi_real = double). */
typedef int (*tick_fn)(const double **arg, double **res, long long *iw, double *w,
                       int mem);

typedef struct {
  PyObject *name;       /* the RobotState attribute */
  double *dst;          /* its place in the state buffer */
  double *flag;         /* 1 when given, 0 when None; NULL: required */
  int ndim;
  npy_intp shape[2];
  size_t bytes;
} Field;

typedef struct {
  tick_fn fn;
  const double **arg;
  double **res;
  long long *iw;
  double *w;
  double *dt;           /* the state buffer's dt entry */
  const double *total;  /* report entries of the acceptance test */
  const double *violation;
  double tol;
  double *memory;       /* memory <- memory_next on acceptance */
  const double *memory_next;
  size_t memory_bytes;
  PyObject *stamp_name;
  int n_fields;
  Field fields[MAX_FIELDS];
} Entry;

static void entry_free(PyObject *capsule) {
  Entry *e = (Entry *)PyCapsule_GetPointer(capsule, "wamqp.entry");
  if (!e) return;
  Py_XDECREF(e->stamp_name);
  for (int i = 0; i < e->n_fields; ++i) Py_XDECREF(e->fields[i].name);
  PyMem_Free(e);
}

static void *as_pointer(PyObject *obj) { return PyLong_AsVoidPtr(obj); }

/* bind(fn, arg, res, iw, w, dt, fields, total, violation, tol, memory, memory_next, n)
 * fn, arg, res, iw, w, dt, total, violation, memory, memory_next: addresses (int);
 * fields: a tuple of (attribute, address, flag address or 0, shape tuple); tol: the
 * largest violation accepted; n: the memory's length. */
static PyObject *bind(PyObject *self, PyObject *args) {
  PyObject *fn, *arg, *res, *iw, *w, *dt, *fields, *total, *violation, *memory, *memory_next;
  double tol;
  Py_ssize_t n_memory;
  if (!PyArg_ParseTuple(args, "OOOOOOO!OOdOOn", &fn, &arg, &res, &iw, &w, &dt,
                        &PyTuple_Type, &fields, &total, &violation, &tol, &memory,
                        &memory_next, &n_memory))
    return NULL;
  if (n_memory < 0) {
    PyErr_SetString(PyExc_ValueError, "the memory's length is negative");
    return NULL;
  }
  Py_ssize_t n = PyTuple_GET_SIZE(fields);
  if (n > MAX_FIELDS) {
    PyErr_Format(PyExc_ValueError, "at most %d state fields, got %zd", MAX_FIELDS, n);
    return NULL;
  }
  Entry *e = (Entry *)PyMem_Calloc(1, sizeof(Entry));
  if (!e) return PyErr_NoMemory();
  e->fn = (tick_fn)as_pointer(fn);
  e->arg = (const double **)as_pointer(arg);
  e->res = (double **)as_pointer(res);
  e->iw = (long long *)as_pointer(iw);
  e->w = (double *)as_pointer(w);
  e->dt = (double *)as_pointer(dt);
  e->total = (const double *)as_pointer(total);
  e->violation = (const double *)as_pointer(violation);
  e->tol = tol;
  e->memory = (double *)as_pointer(memory);
  e->memory_next = (const double *)as_pointer(memory_next);
  e->memory_bytes = (size_t)n_memory * sizeof(double);
  e->stamp_name = PyUnicode_InternFromString("stamp_s");
  if (PyErr_Occurred() || !e->stamp_name) goto fail;
  for (Py_ssize_t i = 0; i < n; ++i) {
    PyObject *attr, *dst, *flag, *shape;
    if (!PyArg_ParseTuple(PyTuple_GET_ITEM(fields, i), "UOOO!", &attr, &dst, &flag,
                          &PyTuple_Type, &shape))
      goto fail;
    Field *f = &e->fields[i];
    Py_ssize_t nd = PyTuple_GET_SIZE(shape);
    if (nd < 1 || nd > 2) {
      PyErr_SetString(PyExc_ValueError, "a state field has 1 or 2 dimensions");
      goto fail;
    }
    Py_INCREF(attr);
    PyUnicode_InternInPlace(&attr);
    f->name = attr;
    e->n_fields = (int)i + 1;
    f->dst = (double *)as_pointer(dst);
    f->flag = (double *)as_pointer(flag);
    f->ndim = (int)nd;
    size_t count = 1;
    for (Py_ssize_t d = 0; d < nd; ++d) {
      f->shape[d] = PyLong_AsSsize_t(PyTuple_GET_ITEM(shape, d));
      if (f->shape[d] < 0) {
        if (!PyErr_Occurred())
          PyErr_SetString(PyExc_ValueError, "a state field's shape is negative");
        goto fail;
      }
      count *= (size_t)f->shape[d];
    }
    f->bytes = count * sizeof(double);
    if (PyErr_Occurred()) goto fail;
  }
  PyObject *capsule = PyCapsule_New(e, "wamqp.entry", entry_free);
  if (capsule) return capsule;
fail:
  Py_XDECREF(e->stamp_name);
  for (int i = 0; i < e->n_fields; ++i) Py_XDECREF(e->fields[i].name);
  PyMem_Free(e);
  return NULL;
}

/* 1: copied; 0: None (flag cleared, zeros); LOAD_SLOW: not the plain case. */
static int load_field(const Field *f, PyObject *value) {
  if (value == Py_None) {
    if (!f->flag) return LOAD_SLOW;
    memset(f->dst, 0, f->bytes);
    *f->flag = 0.0;
    return 0;
  }
  if (!PyArray_Check(value)) return LOAD_SLOW;
  PyArrayObject *a = (PyArrayObject *)value;
  if (PyArray_TYPE(a) != NPY_DOUBLE || !PyArray_ISCARRAY_RO(a) ||
      PyArray_NDIM(a) != f->ndim)
    return LOAD_SLOW;
  const npy_intp *dims = PyArray_DIMS(a);
  for (int d = 0; d < f->ndim; ++d)
    if (dims[d] != f->shape[d]) return LOAD_SLOW;
  memcpy(f->dst, PyArray_DATA(a), f->bytes);
  if (f->flag) *f->flag = 1.0;
  return 1;
}

/* load_run(capsule, state, dt_s) -> the tick's return code (0: success, the memory
 * committed when the report is accepted), or LOAD_SLOW with the tick not run. */
static PyObject *load_run(PyObject *self, PyObject *const *args, Py_ssize_t nargs) {
  if (nargs != 3) {
    PyErr_SetString(PyExc_TypeError, "load_run(capsule, state, dt_s)");
    return NULL;
  }
  Entry *e = (Entry *)PyCapsule_GetPointer(args[0], "wamqp.entry");
  if (!e) return NULL;
  PyObject *state = args[1];
  double dt = PyFloat_AsDouble(args[2]);
  if (dt == -1.0 && PyErr_Occurred()) return NULL;
  PyObject *stamp = PyObject_GetAttr(state, e->stamp_name);
  if (!stamp) return NULL;
  int plain = PyFloat_CheckExact(stamp) && isfinite(PyFloat_AS_DOUBLE(stamp));
  Py_DECREF(stamp);
  if (!plain) return PyLong_FromLong(LOAD_SLOW);
  for (int i = 0; i < e->n_fields; ++i) {
    PyObject *value = PyObject_GetAttr(state, e->fields[i].name);
    if (!value) return NULL;
    int rc = load_field(&e->fields[i], value);
    Py_DECREF(value);
    if (rc == LOAD_SLOW) return PyLong_FromLong(LOAD_SLOW);
  }
  *e->dt = dt;
  int rc = e->fn(e->arg, e->res, e->iw, e->w, 0);
  if (rc == 0 && isfinite(*e->total) && *e->violation <= e->tol)
    memcpy(e->memory, e->memory_next, e->memory_bytes);
  return PyLong_FromLong(rc);
}

static PyMethodDef methods[] = {
    {"bind", bind, METH_VARARGS,
     "bind(fn, arg, res, iw, w, dt, fields, total, violation, tol, memory, memory_next, "
     "n) -> capsule"},
    {"load_run", (PyCFunction)(void (*)(void))load_run, METH_FASTCALL,
     "load_run(capsule, state, dt_s) -> tick return code, or LOAD_SLOW (-1)"},
    {NULL, NULL, 0, NULL}};

static struct PyModuleDef module = {PyModuleDef_HEAD_INIT, "wamqp_entry",
                                    "wamqp's state-in tick entry (see entry.c)", -1,
                                    methods};

PyMODINIT_FUNC PyInit_wamqp_entry(void) {
  import_array();
  PyObject *m = PyModule_Create(&module);
  if (m && PyModule_AddIntConstant(m, "LOAD_SLOW", LOAD_SLOW) < 0) {
    Py_DECREF(m);
    return NULL;
  }
  return m;
}
