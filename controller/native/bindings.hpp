// The Python side of the native cycle: the garbage collector's view of the Native object, the
// controller's `update` as one METH_FASTCALL function, and the module's bindings (the Native
// cycle and the native loop runner). Included once, at the end of impedance_native.cpp.
#pragma once

// The controller holds its Native and the Native its controller (so that a bound `update` keeps
// the controller alive, as a Python bound method does): the collector breaks the cycle.
static int native_traverse(PyObject* self, visitproc visit, void* arg) {
  Py_VISIT(Py_TYPE(self));
  if (!nb::inst_ready(self)) return 0;
  Native* n = nb::inst_ptr<Native>(self);
  Py_VISIT(n->owner.ptr());
  return 0;
}

static int native_clear(PyObject* self) {
  Native* n = nb::inst_ptr<Native>(self);
  n->owner.reset();
  return 0;
}

static PyType_Slot native_slots[] = {{Py_tp_traverse, (void*)native_traverse},
                                     {Py_tp_clear, (void*)native_clear},
                                     {0, nullptr}};

#include "native_loop.hpp"

// `update` as a plain CPython METH_FASTCALL function bound to the Native object (the controller's
// `update` attribute): the leanest call CPython has, no binding dispatcher in between.
static PyObject* native_update(PyObject* self, PyObject* const* args, Py_ssize_t nargs,
                               PyObject* kwnames) {
  static const char* names[4] = {"q", "v", "wrench", "dt"};
  PyObject* a[4] = {nullptr, nullptr, nullptr, nullptr};
  const Py_ssize_t nkw = kwnames ? PyTuple_GET_SIZE(kwnames) : 0;
  if (nargs > 4) {
    PyErr_Format(PyExc_TypeError, "update() takes 4 arguments (q, v, wrench, dt), %zd given",
                 nargs);
    return nullptr;
  }
  for (Py_ssize_t i = 0; i < nargs; ++i) a[i] = args[i];
  for (Py_ssize_t k = 0; k < nkw; ++k) {
    const char* key = PyUnicode_AsUTF8(PyTuple_GET_ITEM(kwnames, k));
    int slot = -1;
    for (int j = 0; key && j < 4; ++j)
      if (std::strcmp(key, names[j]) == 0) slot = j;
    if (slot < 0 || a[slot] != nullptr) {
      PyErr_Format(PyExc_TypeError, "update() got an unexpected or repeated argument %R",
                   PyTuple_GET_ITEM(kwnames, k));
      return nullptr;
    }
    a[slot] = args[nargs + k];
  }
  for (int j = 0; j < 4; ++j)
    if (a[j] == nullptr) {
      PyErr_Format(PyExc_TypeError, "update() missing argument '%s'", names[j]);
      return nullptr;
    }
  try {
    return nb::inst_ptr<Native>(self)->step(a[0], a[1], a[2], a[3]).release().ptr();
  } catch (nb::python_error& e) {
    e.restore();
  } catch (const std::exception& e) {
    PyErr_SetString(PyExc_RuntimeError, e.what());
  }
  return nullptr;
}

static PyMethodDef native_update_def = {
    "update", reinterpret_cast<PyCFunction>(reinterpret_cast<void (*)(void)>(native_update)),
    METH_FASTCALL | METH_KEYWORDS,
    "update(q, v, wrench, dt): ImpedanceController.update on the native cycle."};

static int numpy_api() { return _import_array(); }

NB_MODULE(_impedance_native, mod) {
  if (numpy_api() < 0) throw nb::python_error();
  mod.doc() = "Native cycle of controller.law.ImpedanceController (built on first use).";
  nb::class_<Native>(mod, "Native", nb::type_slots(native_slots))
      .def(nb::init<const std::string&, int, bool, std::vector<int>, std::vector<int>, int, int,
                    double, double, double, std::vector<double>, std::vector<double>,
                    std::vector<double>, bool, bool, Buf, Buf, Buf, Buf, Buf, Buf, Buf, Buf, Buf,
                    Buf, Buf, Buf, Buf>())
      .def("update", &Native::update)
      .def("checked_update", &Native::checked_update)
      .def("step", &Native::step)
      .def("bound_update",
           [](nb::handle self) {
             return nb::steal(PyCFunction_NewEx(&native_update_def, self.ptr(), nullptr));
           })
      .def("checked_step", &Native::checked_step)
      .def("set_glue", &Native::set_glue)
      .def("time_cycles", &Native::time_cycles)
      .def("set_checks", &Native::set_checks)
      .def("rnea_tau", &Native::rnea_tau)
      .def("set_schedule", &Native::set_schedule)
      .def("set_allocation", &Native::set_allocation)
      .def("alloc_reset", &Native::alloc_reset)
      .def_rw("scale_now", &Native::scale_now)
      .def_prop_rw("alloc_saturated", [](Native& s) { return s.ast.saturated; },
                   [](Native& s, bool x) { s.ast.saturated = x; })
      .def_prop_rw("alloc_rate_limited", [](Native& s) { return s.ast.rate_limited; },
                   [](Native& s, bool x) { s.ast.rate_limited = x; })
      .def_prop_rw("alloc_used_qp", [](Native& s) { return s.ast.used_qp; },
                   [](Native& s, bool x) { s.ast.used_qp = x; })
      .def_prop_rw("alloc_solver_ok", [](Native& s) { return s.ast.solver_ok; },
                   [](Native& s, bool x) { s.ast.solver_ok = x; })
      .def_prop_rw("alloc_iterations", [](Native& s) { return s.ast.iterations; },
                   [](Native& s, long long x) { s.ast.iterations = x; })
      .def_rw("blend", &Native::blend)
      .def_rw("ready", &Native::ready)
      .def_rw("saturated", &Native::saturated)
      .def_rw("cycles", &Native::cycles)
      .def_ro("busy", &Native::busy)
      .def_ro("nq", &Native::nq)
      .def_ro("nv", &Native::nv);
  bind_loop(mod);
}
