/* Not a libpython: a shared library with the names of the C API the guard binds first
 * (guard_core.c: py_bind) and the version string of another CPython (FAKE_VERSION, default
 * 3.7.17), for the tests of a $CSTR_FMU_LIBPYTHON or a process libpython the FMUs cannot run on.
 * Nothing here is ever meant to run but Py_GetVersion and Py_IsInitialized. */
#include <stddef.h>
#include <wchar.h>
#ifndef FAKE_VERSION
#define FAKE_VERSION "3.7.17 (default, a fake for the tests)"
#endif
const char *Py_GetVersion(void) { return FAKE_VERSION; }
int Py_IsInitialized(void) { return 0; }
void *PyGILState_GetThisThreadState(void) { return NULL; }
int PyGILState_Ensure(void) { return 0; }
void PyGILState_Release(int s) { (void)s; }
void *PyEval_SaveThread(void) { return NULL; }
void PyEval_RestoreThread(void *t) { (void)t; }
void Py_SetPythonHome(const wchar_t *h) { (void)h; }
wchar_t *Py_DecodeLocale(const char *s, size_t *n) { (void)s; (void)n; return NULL; }
void *PyDict_New(void) { return NULL; }
int PyDict_SetItemString(void *d, const char *k, void *v) { (void)d; (void)k; (void)v; return -1; }
void *PyEval_GetBuiltins(void) { return NULL; }
void *Py_CompileString(const char *s, const char *f, int k) { (void)s; (void)f; (void)k; return NULL; }
void *PyEval_EvalCode(void *c, void *g, void *l) { (void)c; (void)g; (void)l; return NULL; }
void Py_DecRef(void *o) { (void)o; }
int PyErr_ExceptionMatches(void *e) { (void)e; return 0; }
void *PyExc_KeyboardInterrupt = NULL;
void PyErr_Print(void) {}
void PyErr_Clear(void) {}
void PyErr_SetInterrupt(void) {}
