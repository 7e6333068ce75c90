"""Small hand-written C FMUs for testing the co-simulation master (not made by our exporter).

Each test FMU is a few lines of C model code (derivatives, outputs, discrete update, events) dropped
into a generic FMI 2.0 or FMI 3.0 runtime (Co-Simulation and Model Exchange) written here,
compiled with gcc and zipped with a modelDescription.xml generated from the variable list. The FMUs
are loaded by the master through fmpy exactly like third-party FMUs; nothing of the FMI layer is
mocked. The runtimes keep every value as a double (strings apart), but each Get/Set call checks the
type it moves (and, FMI 3, the number of values an array holds), and Model Exchange refuses a
discrete input outside event mode, as a real FMU does.

Every test FMU has extra parameters used by the failure tests: `fail_at` (s; doStep returns
fmi2Error from that communication point on; < 0: never), `nan_at` (s; the first output becomes
NaN from that time on; < 0: never) and `crash_at` (s; < 0: never) with `crash_mode` (what its
doStep then does; FMI 2.0: 1 segfault, 2 abort(), 3 exit(3), 4 hang forever; FMI 3.0: 5 asks to
terminate the simulation, 6 returns early, both with fmi3OK and lastSuccessfulTime = t).

C access to variables: scalar `k` is `V(k)`; vector element `u_sig[3]` (FMI 2 scalars, or an FMI 3
array `Var(dims=...)`) is `VEC(u_sig, 3)`; a String is `S(k)`; states are `X[i]`, derivatives
`DX[i]`, time `TIME`. Model Exchange's event update (`event`, FMI 2.0 and 3.0) fills `e`
(e->nextEventTimeDefined, e->nextEventTime, e->valuesOfContinuousStatesChanged, ...); its event
indicators (`indicators`, `n_indicators` of them) fill `z[i]`.
"""

from __future__ import annotations

import json
import re
import subprocess
import uuid
import zipfile
from dataclasses import dataclass
from pathlib import Path

import pytest

from hamr_cosim.units import parse

# SI base-unit exponents (kg, m, s, A) and factor of the units the test FMUs use, as our own FMUs
# declare them (hamr_cosim.units: the master under test reads only the XML written from these)
UNITS = {name: (*parse(name).exponents[:4], parse(name).factor)
         for name in ("V", "A", "uA", "mm", "m", "m/s", "mm/s", "s", "Hz", "Ohm", "F", "nF", "m/s/A", "1")}


@dataclass
class Var:
    name: str
    causality: str  # input | output | parameter | local
    unit: str | None = None
    start: float | None = 0.0
    deps: list[str] | None = None  # outputs: input names it depends on; None = all (FMI default)
    type: str = "Real"
    min: float | None = None  # declared range (FMI 2 Real and Integer)
    max: float | None = None
    initial: str | None = None  # FMI 2 `initial` of an output ("exact": its start value is settable)
    variability: str | None = None  # FMI 2 variability of an input ("discrete": set in event mode only, ME)
    dims: int | str | None = None  # FMI 3 array: its size, or the name of the structural parameter that sizes it
    items: tuple[str, ...] | None = None  # Enumeration: its items' names, valued 1, 2, ... (type `enum_type`)
    enum_type: str = "Mode"


def vec(base: str, n: int, causality: str, unit: str | None, start: float | None = 0.0, deps=None, type="Real"):
    return [Var(f"{base}[{i}]", causality, unit, start, deps, type) for i in range(1, n + 1)]


def _cname(name: str) -> str:
    return re.sub(r"\W", "_", name.replace("]", ""))


# type codes of the runtimes' TYPE table
TYPE_CODES = {"Real": 0, "Float64": 0, "Float32": 1, "Int8": 2, "UInt8": 3, "Int16": 4, "UInt16": 5, "Int32": 6,
              "Integer": 6, "UInt32": 7, "Int64": 8, "UInt64": 9, "Boolean": 10, "String": 11, "Enumeration": 12,
              "Binary": 13, "Clock": 14}  # FMI 3 Binary and Clock: declared only (no Get/Set in the runtime)
_TYPE_ENUM = ("enum { T_F64, T_F32, T_I8, T_U8, T_I16, T_U16, T_I32, T_U32, T_I64, T_U64, T_BOOL, T_STR, T_ENUM };\n")

# the model's macros and hooks, shared by both runtimes (the Inst struct comes before it)
_MODEL_GLUE = r"""
#define V(k) (m->r[VR_##k])
#define VEC(b, i) (m->r[VR_##b##_1 + (i) - 1])
#define X (m->x)
#define DX (m->dx)
#define TIME (m->time)
static void model_init(Inst* m) { (void)m; MODEL_INIT }
static void model_derivatives(Inst* m) { (void)m; MODEL_DERIVATIVES }
static void model_outputs(Inst* m) { (void)m; MODEL_OUTPUTS }
static void model_discrete(Inst* m, double h) { (void)m; (void)h; MODEL_DISCRETE }
static void model_indicators(Inst* m, double* z) { (void)m; (void)z; MODEL_INDICATORS }
static void outputs(Inst* m) {
  model_outputs(m);
  if (V(nan_at) >= 0 && m->time >= V(nan_at) - 1e-12) m->r[FIRST_OUTPUT] = NAN;
}
"""

FMI2_RUNTIME = r"""
#include <math.h>
#include <signal.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <unistd.h>
typedef void* fmi2Component; typedef unsigned int fmi2ValueReference; typedef double fmi2Real;
typedef int fmi2Integer; typedef int fmi2Boolean; typedef const char* fmi2String;
typedef struct { void (*logger)(void*, fmi2String, int, fmi2String, fmi2String, ...);
  void* a; void* f; void* s; void* env; } fmi2CallbackFunctions;
typedef struct { fmi2Boolean newDiscreteStatesNeeded, terminateSimulation,
  nominalsOfContinuousStatesChanged, valuesOfContinuousStatesChanged, nextEventTimeDefined;
  fmi2Real nextEventTime; } fmi2EventInfo;
typedef struct { double r[NR + 1]; double x[NX + 1]; double dx[NX + 1]; double time;
  const fmi2CallbackFunctions* cb; char name[128]; char* s[NR + 1]; int me, event_mode; } Inst;
static const int DISCRETE_INPUT[NR + 1] = { DISCRETE_INPUTS 0 };
static const int TYPE[NV + 1] = { TYPES 0 };  /* the declared type of each value reference (T_*) */
#define S(k) (m->s[VR_##k] ? m->s[VR_##k] : "")
""" + _MODEL_GLUE + r"""const char* fmi2GetTypesPlatform(void) { return "default"; }
const char* fmi2GetVersion(void) { return "2.0"; }
int fmi2SetDebugLogging(void* c, int l, size_t n, const char* cat[]) { return 0; }
void* fmi2Instantiate(const char* name, int type, const char* guid, const char* res,
                      const fmi2CallbackFunctions* cb, int vis, int log) {
  Inst* m = calloc(1, sizeof(Inst)); m->cb = cb; snprintf(m->name, 128, "%s", name);
  m->me = type == 0; m->event_mode = 1;  /* instantiated and initialisation: discrete inputs may be set */
  START_VALUES
  model_init(m); return m; }
void fmi2FreeInstance(void* c) { Inst* m = c; for (int i = 0; i <= NR; i++) free(m->s[i]); free(c); }
int fmi2SetupExperiment(void* c, int td, double tol, double t0, int sd, double t1) {
  ((Inst*)c)->time = t0; return 0; }
int fmi2EnterInitializationMode(void* c) { return 0; }
int fmi2ExitInitializationMode(void* c) { model_init((Inst*)c); outputs((Inst*)c); return 0; }
int fmi2Terminate(void* c) { return 0; }
int fmi2Reset(void* c) { return 0; }
static int wrong(Inst* m, const char* call, unsigned vr, const char* why) {
  if (m->cb && m->cb->logger) m->cb->logger(m->cb->env, m->name, 3, "logStatusError", "%s: value reference %u %s", call, vr, why);
  return 3; }
/* each call checks the type it moves, as a real FMU does: the master must pick the right one */
#define ACCESS2(NAME, CT, CODE, CODE2) \
int fmi2Get##NAME(void* c, const fmi2ValueReference vr[], size_t n, CT v[]) { \
  Inst* m = c; outputs(m); for (size_t i = 0; i < n; i++) { \
    if (vr[i] >= NR || (TYPE[vr[i]] != CODE && TYPE[vr[i]] != CODE2)) return wrong(m, "fmi2Get" #NAME, vr[i], "is not of this type"); \
    v[i] = (CT)m->r[vr[i]]; } \
  return 0; } \
int fmi2Set##NAME(void* c, const fmi2ValueReference vr[], size_t n, const CT v[]) { \
  Inst* m = c; for (size_t i = 0; i < n; i++) { \
    if (vr[i] >= NR || (TYPE[vr[i]] != CODE && TYPE[vr[i]] != CODE2)) return wrong(m, "fmi2Set" #NAME, vr[i], "is not of this type"); \
    if (m->me && !m->event_mode && DISCRETE_INPUT[vr[i]])  /* FMI 2.0 ME: only in event mode */ \
      return wrong(m, "fmi2Set" #NAME, vr[i], "is a discrete input set in continuous-time mode"); \
    m->r[vr[i]] = (double)v[i]; } \
  return 0; }
ACCESS2(Real, double, T_F64, T_F64)
ACCESS2(Integer, int, T_I32, T_ENUM)
ACCESS2(Boolean, int, T_BOOL, T_BOOL)
int fmi2GetString(void* c, const fmi2ValueReference vr[], size_t n, const char* v[]) {
  Inst* m = c; for (size_t i = 0; i < n; i++) { if (vr[i] >= NR || TYPE[vr[i]] != T_STR) return wrong(m, "fmi2GetString", vr[i], "is not a String");
    v[i] = m->s[vr[i]] ? m->s[vr[i]] : ""; } return 0; }
int fmi2SetString(void* c, const fmi2ValueReference vr[], size_t n, const char* v[]) {
  Inst* m = c; for (size_t i = 0; i < n; i++) { if (vr[i] >= NR || TYPE[vr[i]] != T_STR) return wrong(m, "fmi2SetString", vr[i], "is not a String");
    free(m->s[vr[i]]); m->s[vr[i]] = strdup(v[i]); } return 0; }
static void rhs(Inst* m, const double* x, double* k) {
  double save[NX + 1]; memcpy(save, m->x, sizeof save); memcpy(m->x, x, sizeof save);
  model_derivatives(m); memcpy(k, m->dx, sizeof save); memcpy(m->x, save, sizeof save); }
int fmi2DoStep(void* c, double t, double h, int noSet) {
  Inst* m = c;
  if (V(crash_at) >= 0 && t >= V(crash_at) - 1e-12) {
    switch ((int)V(crash_mode)) {
      case 1: raise(SIGSEGV); break;
      case 2: abort();
      case 3: exit(3);
      case 4: for (;;) sleep(1);
    } }
  if (V(fail_at) >= 0 && t >= V(fail_at) - 1e-12) {
    if (m->cb && m->cb->logger) m->cb->logger(m->cb->env, m->name, 3, "logError", "failing as asked at t = %g", t);
    return 3; }
  int ns = SUBSTEPS; double dt = h / ns;
  for (int s = 0; s < ns && NX > 0; s++) {
    double k1[NX + 1], k2[NX + 1], k3[NX + 1], k4[NX + 1], y[NX + 1];
    m->time = t + s * dt; rhs(m, m->x, k1);
    for (int i = 0; i < NX; i++) y[i] = m->x[i] + 0.5 * dt * k1[i];
    m->time = t + (s + 0.5) * dt; rhs(m, y, k2);
    for (int i = 0; i < NX; i++) y[i] = m->x[i] + 0.5 * dt * k2[i];
    rhs(m, y, k3);
    for (int i = 0; i < NX; i++) y[i] = m->x[i] + dt * k3[i];
    m->time = t + (s + 1) * dt; rhs(m, y, k4);
    for (int i = 0; i < NX; i++) m->x[i] += dt / 6 * (k1[i] + 2 * k2[i] + 2 * k3[i] + k4[i]);
  }
  m->time = t + h; model_discrete(m, h); outputs(m); return 0; }
int fmi2SetTime(void* c, double t) { ((Inst*)c)->time = t; return 0; }
int fmi2SetContinuousStates(void* c, const double x[], size_t n) { memcpy(((Inst*)c)->x, x, n * sizeof(double)); return 0; }
int fmi2GetContinuousStates(void* c, double x[], size_t n) { memcpy(x, ((Inst*)c)->x, n * sizeof(double)); return 0; }
int fmi2GetDerivatives(void* c, double dx[], size_t n) { Inst* m = c; model_derivatives(m); memcpy(dx, m->dx, n * sizeof(double)); return 0; }
int fmi2GetNominalsOfContinuousStates(void* c, double x[], size_t n) { for (size_t i = 0; i < n; i++) x[i] = 1.0; return 0; }
int fmi2GetEventIndicators(void* c, double z[], size_t n) { model_indicators((Inst*)c, z); return 0; }
int fmi2EnterEventMode(void* c) { ((Inst*)c)->event_mode = 1; return 0; }
int fmi2EnterContinuousTimeMode(void* c) { ((Inst*)c)->event_mode = 0; return 0; }
static void model_event(Inst* m, fmi2EventInfo* e) { (void)m; (void)e; MODEL_EVENT }
int fmi2NewDiscreteStates(void* c, fmi2EventInfo* e) { memset(e, 0, sizeof *e); model_event((Inst*)c, e); return 0; }
int fmi2CompletedIntegratorStep(void* c, int ns, int* ev, int* term) {
  Inst* m = c; *ev = 0; *term = 0;
  if (V(fail_at) >= 0 && m->time >= V(fail_at) - 1e-12) {
    if (m->cb && m->cb->logger) m->cb->logger(m->cb->env, m->name, 3, "logError", "failing as asked at t = %g", m->time);
    return 3; }
  return 0; }
"""

FMI3_RUNTIME = r"""
#include <math.h>
#include <stdbool.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
typedef struct { double r[NR + 1]; double x[NX + 1]; double dx[NX + 1]; double time; char* s[NR + 1];
  int me, event_mode; } Inst;
typedef struct { int newDiscreteStatesNeeded, terminateSimulation, nominalsOfContinuousStatesChanged,
  valuesOfContinuousStatesChanged, nextEventTimeDefined; double nextEventTime; } EventInfo;
static const int DISCRETE_INPUT[NV + 1] = { DISCRETE_INPUTS 0 };
static const int OFF[NV + 1] = { OFFSETS 0 };  /* value reference -> first slot in r */
static const int SIZE[NV + 1] = { SIZES 0 };  /* value reference -> number of elements (arrays) */
static const int TYPE[NV + 1] = { TYPES 0 };
#define S(k) (m->s[VR_##k] ? m->s[VR_##k] : "")
""" + _MODEL_GLUE + r"""/* each call checks the type it moves and the number of values, as a real FMU does */
#define ACCESS3(NAME, CT, CODE, CODE2) \
int fmi3Get##NAME(void* c, const uint32_t vr[], size_t n, CT v[], size_t nv) { \
  Inst* m = c; outputs(m); size_t k = 0; \
  for (size_t i = 0; i < n; i++) { if (vr[i] >= NV || (TYPE[vr[i]] != CODE && TYPE[vr[i]] != CODE2)) return 3; \
    for (int j = 0; j < SIZE[vr[i]]; j++) { if (k >= nv) return 3; v[k++] = (CT)m->r[OFF[vr[i]] + j]; } } \
  return k == nv ? 0 : 3; } \
int fmi3Set##NAME(void* c, const uint32_t vr[], size_t n, const CT v[], size_t nv) { \
  Inst* m = c; size_t k = 0; \
  for (size_t i = 0; i < n; i++) { if (vr[i] >= NV || (TYPE[vr[i]] != CODE && TYPE[vr[i]] != CODE2)) return 3; \
    if (m->me && !m->event_mode && DISCRETE_INPUT[vr[i]]) return 3;  /* ME: discrete inputs in event mode only */ \
    for (int j = 0; j < SIZE[vr[i]]; j++) { if (k >= nv) return 3; m->r[OFF[vr[i]] + j] = (double)v[k++]; } } \
  return k == nv ? 0 : 3; }
ACCESS3(Float64, double, T_F64, T_F64) ACCESS3(Float32, float, T_F32, T_F32)
ACCESS3(Int8, int8_t, T_I8, T_I8) ACCESS3(UInt8, uint8_t, T_U8, T_U8) ACCESS3(Int16, int16_t, T_I16, T_I16)
ACCESS3(UInt16, uint16_t, T_U16, T_U16) ACCESS3(Int32, int32_t, T_I32, T_I32) ACCESS3(UInt32, uint32_t, T_U32, T_U32)
ACCESS3(Int64, int64_t, T_I64, T_ENUM) ACCESS3(UInt64, uint64_t, T_U64, T_U64) ACCESS3(Boolean, bool, T_BOOL, T_BOOL)
int fmi3GetString(void* c, const uint32_t vr[], size_t n, const char* v[], size_t nv) {
  Inst* m = c; for (size_t i = 0; i < n; i++) { if (vr[i] >= NV || TYPE[vr[i]] != T_STR) return 3;
    v[i] = m->s[OFF[vr[i]]] ? m->s[OFF[vr[i]]] : ""; } return 0; }
int fmi3SetString(void* c, const uint32_t vr[], size_t n, const char* const v[], size_t nv) {
  Inst* m = c; for (size_t i = 0; i < n; i++) { if (vr[i] >= NV || TYPE[vr[i]] != T_STR) return 3;
    free(m->s[OFF[vr[i]]]); m->s[OFF[vr[i]]] = strdup(v[i]); } return 0; }
const char* fmi3GetVersion(void) { return "3.0"; }
int fmi3SetDebugLogging(void* c, bool l, size_t n, const char* cat[]) { return 0; }
void* fmi3InstantiateCoSimulation(const char* name, const char* token, const char* res, bool vis,
    bool log, bool evm, bool early, const uint32_t* req, size_t nreq, void* env, void* logm, void* upd) {
  Inst* m = calloc(1, sizeof(Inst));
  START_VALUES
  model_init(m); return m; }
void* fmi3InstantiateModelExchange(const char* name, const char* token, const char* res, bool vis, bool log,
    void* env, void* logm) {
  Inst* m = calloc(1, sizeof(Inst)); m->me = 1; m->event_mode = 1;  /* instantiated, initialisation: like event mode */
  START_VALUES
  model_init(m); return m; }
int fmi3EnterEventMode(void* c) { ((Inst*)c)->event_mode = 1; return 0; }
int fmi3EnterContinuousTimeMode(void* c) { ((Inst*)c)->event_mode = 0; return 0; }
static void model_event(Inst* m, EventInfo* e) { (void)m; (void)e; MODEL_EVENT }
int fmi3UpdateDiscreteStates(void* c, bool* needed, bool* term, bool* nominals, bool* values, bool* defined, double* next) {
  EventInfo e; memset(&e, 0, sizeof e); model_event((Inst*)c, &e);
  *needed = e.newDiscreteStatesNeeded; *term = e.terminateSimulation; *nominals = e.nominalsOfContinuousStatesChanged;
  *values = e.valuesOfContinuousStatesChanged; *defined = e.nextEventTimeDefined; *next = e.nextEventTime; return 0; }
int fmi3CompletedIntegratorStep(void* c, bool noSet, bool* ev, bool* term) { *ev = false; *term = false; return 0; }
int fmi3SetTime(void* c, double t) { ((Inst*)c)->time = t; return 0; }
int fmi3SetContinuousStates(void* c, const double x[], size_t n) { memcpy(((Inst*)c)->x, x, n * sizeof(double)); return 0; }
int fmi3GetContinuousStates(void* c, double x[], size_t n) { memcpy(x, ((Inst*)c)->x, n * sizeof(double)); return 0; }
int fmi3GetContinuousStateDerivatives(void* c, double dx[], size_t n) {
  Inst* m = c; model_derivatives(m); memcpy(dx, m->dx, n * sizeof(double)); return 0; }
int fmi3GetNominalsOfContinuousStates(void* c, double x[], size_t n) { for (size_t i = 0; i < n; i++) x[i] = 1.0; return 0; }
int fmi3GetEventIndicators(void* c, double z[], size_t n) { model_indicators((Inst*)c, z); return 0; }
int fmi3GetNumberOfEventIndicators(void* c, size_t* n) { *n = NZ; return 0; }
int fmi3GetNumberOfContinuousStates(void* c, size_t* n) { *n = NX; return 0; }
void fmi3FreeInstance(void* c) { Inst* m = c; for (int i = 0; i <= NR; i++) free(m->s[i]); free(c); }
int fmi3EnterInitializationMode(void* c, bool td, double tol, double t0, bool sd, double t1) {
  ((Inst*)c)->time = t0; return 0; }
int fmi3ExitInitializationMode(void* c) { model_init((Inst*)c); outputs((Inst*)c); return 0; }
int fmi3Terminate(void* c) { return 0; }
int fmi3DoStep(void* c, double t, double h, bool noSet, bool* ev, bool* term, bool* early, double* last) {
  Inst* m = c; *ev = false; *term = false; *early = false;
  if (V(fail_at) >= 0 && t >= V(fail_at) - 1e-12) { *last = t; return 3; }
  if (V(crash_at) >= 0 && t >= V(crash_at) - 1e-12 && (V(crash_mode) == 5 || V(crash_mode) == 6)) {
    *last = t; if (V(crash_mode) == 5) *term = true; else *early = true; return 0; }
  int ns = SUBSTEPS; double dt = h / ns;
  for (int s = 0; s < ns && NX > 0; s++) {
    m->time = t + s * dt; model_derivatives(m);
    for (int i = 0; i < NX; i++) m->x[i] += dt * m->dx[i];
  }
  m->time = t + h; model_discrete(m, h); outputs(m); *last = t + h; return 0; }
"""


def build_test_fmu(
    out_dir: Path,
    model_id: str,
    variables: list[Var],
    *,
    n_states: int = 0,
    init: str = "",
    derivatives: str = "",
    outputs: str = "",
    discrete: str = "",
    event: str = "",
    indicators: str = "",
    n_indicators: int = 0,
    substeps: int = 8,
    fmi: int = 2,
    interfaces: tuple[str, ...] = ("cs", "me"),
    units: dict | None = None,
) -> Path:
    """Compile the model into `out_dir/<model_id>.fmu` and return its path. `units` adds or
    replaces unit definitions of UNITS (name -> (kg, m, s, A, factor); the factor as written)."""
    variables = [*variables, Var("fail_at", "parameter", "s", -1.0), Var("nan_at", "parameter", "s", -1.0),
                 Var("crash_at", "parameter", "s", -1.0), Var("crash_mode", "parameter", "1", 0.0)]
    build = out_dir / f"{model_id}_src"
    build.mkdir(parents=True, exist_ok=True)
    index = {v.name: i for i, v in enumerate(variables)}
    sizes = [_size(v, variables) for v in variables]
    if fmi == 2:
        assert all(n == 1 for n in sizes), "FMI 2 has no arrays: declare vectors of scalars (vec)"
    offsets = [sum(sizes[:i]) for i in range(len(variables))]
    first_output = offsets[next(i for i, v in enumerate(variables) if v.causality == "output")]
    defines = [f"#define VR_{_cname(v.name)} {offsets[i]}" for i, v in enumerate(variables)]
    defines += [f"#define VR_{_cname(v.name)}_1 {offsets[i]}" for i, v in enumerate(variables) if v.dims is not None]
    starts = []
    for i, v in enumerate(variables):
        if v.start is None or v.type in ("Binary", "Clock"):
            continue
        if v.type == "String":
            starts.append(f"m->s[{offsets[i]}] = strdup({json.dumps(v.start)});")
            continue
        values = list(v.start) if isinstance(v.start, (list, tuple)) else [v.start] * sizes[i]
        starts += [f"m->r[{offsets[i] + j}] = {float(x)!r};" for j, x in enumerate(values)]
    header = "\n".join(
        [f"#define NR {sum(sizes)}", f"#define NV {len(variables)}", f"#define NX {n_states}", f"#define NZ {n_indicators}", f"#define SUBSTEPS {substeps}",
         f"#define FIRST_OUTPUT {first_output}", _TYPE_ENUM, *defines]
    )
    runtime = FMI2_RUNTIME if fmi == 2 else FMI3_RUNTIME
    discrete_inputs = "".join(f"{int(v.variability == 'discrete' or TYPE_CODES[v.type] != 0)}, " for v in variables)
    for key, text in {"MODEL_INIT": init, "MODEL_DERIVATIVES": derivatives, "MODEL_OUTPUTS": outputs,
                      "MODEL_DISCRETE": discrete, "MODEL_EVENT": event, "MODEL_INDICATORS": indicators, "START_VALUES": "\n  ".join(starts),
                      "DISCRETE_INPUTS": discrete_inputs, "OFFSETS": "".join(f"{o}, " for o in offsets),
                      "SIZES": "".join(f"{n}, " for n in sizes),
                      "TYPES": "".join(f"{TYPE_CODES[v.type]}, " for v in variables)}.items():
        runtime = runtime.replace(key, text)
    # fmpy binds every function of the FMI API; the ones these FMUs do not need return fmi2Error.
    from fmpy.fmi2 import FMU2Model, FMU2Slave
    from fmpy.fmi3 import FMU3Model, FMU3Slave

    prefix = "fmi2" if fmi == 2 else "fmi3"
    api = sorted({n for cls in ((FMU2Model, FMU2Slave) if fmi == 2 else (FMU3Model, FMU3Slave)) for n in dir(cls) if n.startswith(prefix)})
    generated = {f"{prefix}{op}{name}" for name in re.findall(r"ACCESS[23]\((\w+),", runtime) for op in ("Get", "Set")}
    stubs = "\n".join(f"int {n}(void) {{ return 3; }}" for n in api
                       if n not in generated and not re.search(rf"\b{n}\(", runtime))
    src = build / f"{model_id}.c"
    src.write_text(header + "\n" + runtime + "\n" + stubs + "\n")
    platform = "linux64" if fmi == 2 else "x86_64-linux"
    so = build / "binaries" / platform / f"{model_id}.so"
    so.parent.mkdir(parents=True, exist_ok=True)
    subprocess.run(["gcc", "-shared", "-fPIC", "-O1", "-o", str(so), str(src), "-lm"], check=True)
    xml = _model_description(model_id, variables, index, n_states, fmi, interfaces, {**UNITS, **(units or {})}, n_indicators)
    fmu = out_dir / f"{model_id}.fmu"
    with zipfile.ZipFile(fmu, "w") as z:
        z.writestr("modelDescription.xml", xml)
        z.write(so, f"binaries/{platform}/{model_id}.so")
        z.write(src, f"sources/{model_id}.c")
    return fmu


def _size(v: Var, variables: list[Var]) -> int:
    if v.dims is None:
        return 1
    if isinstance(v.dims, int):
        return v.dims
    return int(next(w.start for w in variables if w.name == v.dims))


def _start_text(v: Var) -> str:
    """A start value as modelDescription.xml writes it (arrays: the elements, space-separated)."""
    if v.type == "String":
        return str(v.start)
    values = list(v.start) if isinstance(v.start, (list, tuple)) else [v.start]
    if v.type == "Boolean":
        return " ".join("true" if x else "false" for x in values)
    if v.type in ("Real", "Float64", "Float32"):
        return " ".join(repr(float(x)) for x in values)
    return " ".join(str(int(x)) for x in values)


def _enumeration_types(variables: list[Var], fmi: int) -> str:
    types = {}
    for v in variables:
        if v.type == "Enumeration":
            types[v.enum_type] = "".join(f'<Item name="{n}" value="{i}"/>' for i, n in enumerate(v.items, 1))
    if not types:
        return ""
    if fmi == 2:
        return "<TypeDefinitions>" + "".join(f'<SimpleType name="{n}"><Enumeration>{items}</Enumeration></SimpleType>'
                                             for n, items in types.items()) + "</TypeDefinitions>"
    return "<TypeDefinitions>" + "".join(f'<EnumerationType name="{n}">{items}</EnumerationType>'
                                         for n, items in types.items()) + "</TypeDefinitions>"


def _model_description(model_id, variables, index, n_states, fmi, interfaces, unit_defs, n_indicators=0) -> str:
    token = "{" + str(uuid.uuid5(uuid.NAMESPACE_URL, model_id)) + "}"
    used = sorted({v.unit for v in variables if v.unit})
    units = []
    for u in used:
        kg, m, s, a, factor = unit_defs[u]
        attrs = " ".join(f'{k}="{e}"' for k, e in zip(("kg", "m", "s", "A"), (kg, m, s, a)) if e)
        shown = factor if isinstance(factor, str) else repr(factor)
        units.append(f'<Unit name="{u}"><BaseUnit {attrs} factor="{shown}"/></Unit>')
    outputs = [v for v in variables if v.causality == "output"]
    if fmi == 2:
        sv = []
        for v in variables:
            variability = ' variability="fixed"' if v.causality == "parameter" else (
                ' variability="discrete"' if v.type != "Real" or v.variability == "discrete" else "")
            initial = f' initial="{v.initial}"' if v.initial else (
                ' initial="exact"' if v.causality in ("parameter", "local") else "")
            unit = f' unit="{v.unit}"' if v.unit else ""
            start = (f' start="{_start_text(v)}"' if v.start is not None and (v.causality != "output" or v.initial in ("exact", "approx"))
                     else "")
            if v.type == "String":
                start = f' start="{v.start}"'
            bounds = "".join(f' {k}="{b!r}"' for k, b in (("min", v.min), ("max", v.max)) if b is not None)
            declared = f' declaredType="{v.enum_type}"' if v.type == "Enumeration" else ""
            sv.append(f'<ScalarVariable name="{v.name}" valueReference="{index[v.name]}" causality="{v.causality}"'
                      f'{variability}{initial}><{v.type}{declared}{unit}{start}{bounds}/></ScalarVariable>')
        outs = []
        for v in outputs:
            deps = "" if v.deps is None else f' dependencies="{" ".join(str(index[d] + 1) for d in v.deps)}"'
            outs.append(f'<Unknown index="{index[v.name] + 1}"{deps}/>')
        # Model Exchange needs the states and derivatives declared (fmpy counts <Derivatives>);
        # their value references lie past the runtime's table, the master never reads them.
        ders = []
        for i in range(n_states):
            n = len(sv)
            sv.append(f'<ScalarVariable name="_x[{i + 1}]" valueReference="{10000 + i}" causality="local"><Real/></ScalarVariable>')
            sv.append(f'<ScalarVariable name="der(_x[{i + 1}])" valueReference="{20000 + i}" causality="local">'
                      f'<Real derivative="{n + 1}"/></ScalarVariable>')
            ders.append(f'<Unknown index="{n + 2}"/>')
        derivs = f"<Derivatives>{''.join(ders)}</Derivatives>" if ders else ""
        kinds = ""
        if "cs" in interfaces:
            kinds += f'<CoSimulation modelIdentifier="{model_id}" canHandleVariableCommunicationStepSize="true"/>'
        if "me" in interfaces:
            kinds += f'<ModelExchange modelIdentifier="{model_id}"/>'
        return (
            f'<?xml version="1.0" encoding="UTF-8"?>\n<fmiModelDescription fmiVersion="2.0" modelName="{model_id}" '
            f'guid="{token}" variableNamingConvention="structured" numberOfEventIndicators="{n_indicators}">{kinds}'
            f'<UnitDefinitions>{"".join(units)}</UnitDefinitions>{_enumeration_types(variables, 2)}'
            f'<ModelVariables>{"".join(sv)}</ModelVariables><ModelStructure><Outputs>{"".join(outs)}</Outputs>{derivs}</ModelStructure></fmiModelDescription>'
        )
    fv = [f'<Float64 name="time" valueReference="{len(variables)}" causality="independent" variability="continuous"/>']
    for v in variables:  # the runtime keeps doubles (and strings); the type is declared and checked by each call
        kind = "Float64" if v.type == "Real" else v.type
        variability = (' variability="fixed"' if v.causality in ("parameter", "structuralParameter") else
                       ' variability="discrete"' if kind not in ("Float64", "Float32") or v.variability == "discrete" else "")
        unit = f' unit="{v.unit}"' if v.unit and kind in ("Float64", "Float32") else ""
        declared = f' declaredType="{v.enum_type}"' if kind == "Enumeration" else ""
        shows_start = (v.start is not None and kind != "Clock"
                       and (v.causality != "output" or v.initial in ("exact", "approx")))
        if kind == "Clock":
            variability = ' variability="discrete" intervalVariability="triggered"'
        initial = f' initial="{v.initial}"' if v.initial else (' initial="exact"' if v.causality == "local" and shows_start else "")
        start = f' start="{_start_text(v)}"' if shows_start and kind not in ("String", "Binary") else ""
        bounds = "".join(f' {k}="{b!r}"' for k, b in (("min", v.min), ("max", v.max)) if b is not None)
        inner = f'<Start value="{v.start}"/>' if kind in ("String", "Binary") and shows_start else ""
        if v.dims is not None:
            inner += (f'<Dimension start="{v.dims}"/>' if isinstance(v.dims, int)
                      else f'<Dimension valueReference="{index[v.dims]}"/>')
        fv.append(f'<{kind} name="{v.name}" valueReference="{index[v.name]}" causality="{v.causality}"'
                  f'{variability}{initial}{declared}{unit}{start}{bounds}' + (f'>{inner}</{kind}>' if inner else '/>'))
    outs = []
    for v in outputs:
        deps = "" if v.deps is None else f' dependencies="{" ".join(str(index[d]) for d in v.deps)}"'
        outs.append(f'<Output valueReference="{index[v.name]}"{deps}/>')
    if "me" in interfaces:  # Model Exchange: states, derivatives, event indicators (past the runtime's table)
        for i in range(n_states):
            fv.append(f'<Float64 name="_x[{i + 1}]" valueReference="{10000 + i}" causality="local"/>')
            fv.append(f'<Float64 name="der(_x[{i + 1}])" valueReference="{20000 + i}" causality="local" derivative="{10000 + i}"/>')
            outs.append(f'<ContinuousStateDerivative valueReference="{20000 + i}"/>')
        for i in range(n_indicators):
            fv.append(f'<Float64 name="_z[{i + 1}]" valueReference="{30000 + i}" causality="local"/>')
            outs.append(f'<EventIndicator valueReference="{30000 + i}"/>')
    return (
        f'<?xml version="1.0" encoding="UTF-8"?>\n<fmiModelDescription fmiVersion="3.0" modelName="{model_id}" '
        f'instantiationToken="{token}" variableNamingConvention="structured">'
        + (f'<CoSimulation modelIdentifier="{model_id}" canHandleVariableCommunicationStepSize="true"/>'
           if "cs" in interfaces else "")
        + (f'<ModelExchange modelIdentifier="{model_id}"/>' if "me" in interfaces else "")
        + (f'<ScheduledExecution modelIdentifier="{model_id}"/>' if "se" in interfaces else "")
        + f'<UnitDefinitions>{"".join(units)}</UnitDefinitions>{_enumeration_types(variables, 3)}'
        f'<ModelVariables>{"".join(fv)}</ModelVariables>'
        f'<ModelStructure>{"".join(outs)}</ModelStructure></fmiModelDescription>'
    )


# ---------------------------------------------------------------------------------------------
# The test models: a toy HAMR loop with the piezo_drive ports of fmus/PORTS.md.

def circuit_fmu(out_dir: Path, model_id="circuit", current_unit="uA", fmi=2, interfaces=("cs", "me")) -> Path:
    """First-order circuit with the piezo_drive ports: C du_act/dt = (u_sig - u_act)/Rs - v/X.
    `current_unit="A"` makes the plain-SI third-party variant (i_shunt in A instead of uA)."""
    scale = {"uA": 1e6, "A": 1.0}[current_unit]
    variables = [
        *vec("u_sig", 8, "input", "V", 112.5),
        *vec("tip_velocity", 8, "input", "m/s", 0.0),
        *vec("u_act", 8, "output", "V", deps=[]),
        *vec("i_shunt", 8, "output", current_unit, deps=[f"u_sig[{i}]" for i in range(1, 9)]),
        Var("Rs", "parameter", "Ohm", 2.0e5),
        Var("C", "parameter", "F", 1.0e-8),
        Var("X", "parameter", "m/s/A", 1.0e4),
    ]
    return build_test_fmu(
        out_dir, model_id, variables, n_states=8, fmi=fmi, interfaces=interfaces,
        init="for (int i = 0; i < 8; i++) X[i] = VEC(u_sig, i + 1);",
        derivatives="for (int i = 0; i < 8; i++) DX[i] = ((VEC(u_sig, i + 1) - X[i]) / V(Rs)"
                    " - VEC(tip_velocity, i + 1) / V(X)) / V(C);",
        outputs="for (int i = 0; i < 8; i++) { VEC(u_act, i + 1) = X[i];"
                f" VEC(i_shunt, i + 1) = {scale!r} * (VEC(u_sig, i + 1) - X[i]) / V(Rs); }}",
    )


def controller_fmu(out_dir: Path, model_id="controller", feedthrough=False) -> Path:
    """Open-loop trot-like drive: u_sig = 112.5 + amp sin(2 pi f t + phase), + Kp (0 - leg_est_x).
    `plan_rows` reports the number of lines of the file named by the String parameter `plan_file`
    (so a test sees which plan the master handed over)."""
    deps = [f"leg_est_x[{i}]" for i in range(1, 5)] if feedthrough else []
    variables = [
        *vec("leg_est_x", 4, "input", "mm", 0.0),
        *vec("u_sig", 8, "output", "V", deps=deps),
        Var("plan_rows", "output", "1", deps=[]),
        Var("frequency", "parameter", "Hz", 10.0),
        Var("amplitude", "parameter", "V", 100.0),
        Var("Kp", "parameter", "1", 0.0),
        Var("Kp_swing", "parameter", "1", 0.0),
        Var("Kd_lift", "parameter", "1", 0.0),
        Var("plan_file", "parameter", None, "", type="String"),
    ]
    return build_test_fmu(
        out_dir, model_id, variables,
        init="V(plan_rows) = -1; if (S(plan_file)[0]) { FILE* f = fopen(S(plan_file), \"r\"); if (f) { int c, n = 0;"
             " while ((c = fgetc(f)) != EOF) n += c == '\\n'; fclose(f); V(plan_rows) = n; } }",
        outputs="for (int i = 0; i < 8; i++) { double ph = (i % 2) * 1.5707963 + ((i / 2) % 3 == 0 ? 0 : 3.1415926);"
                " double u = 112.5 + V(amplitude) * sin(6.283185307 * V(frequency) * TIME + ph)"
                " - V(Kp) * VEC(leg_est_x, i / 2 + 1);"
                " VEC(u_sig, i + 1) = u < 0 ? 0 : (u > 225 ? 225 : u); }",
    )  # plan_rows keeps the value model_init computed


def mechanics_fmu(out_dir: Path, model_id="mechanics") -> Path:
    """Toy legs: each actuator tip is a damped oscillator driven by (u_act - 112.5); the body moves
    forward when the swing tips move back while the lift tips are down."""
    variables = [
        *vec("u_act", 8, "input", "V", 112.5),
        *vec("tip_deflection", 8, "output", "mm", deps=[]),
        *vec("tip_velocity", 8, "output", "m/s", deps=[]),
        *vec("leg_x", 4, "output", "mm", deps=[]),
        *vec("foot_x", 4, "output", "mm", deps=[]),
        Var("com_x", "output", "mm", deps=[]),
        Var("com_z", "output", "mm", deps=[]),
        Var("mu", "parameter", "1", 0.5),
    ]
    # States: 8 deflections (mm), 8 velocities (m/s = mm/ms), body x (mm).
    return build_test_fmu(
        out_dir, model_id, variables, n_states=17,
        derivatives="double w = 6.283185307 * 200.0, push = 0;"
                    " for (int i = 0; i < 8; i++) { DX[i] = 1000.0 * X[8 + i];"
                    " DX[8 + i] = 1e-3 * w * w * (0.001 * (VEC(u_act, i + 1) - 112.5) - X[i]) - 2 * 0.3 * w * X[8 + i]; }"
                    " for (int l = 0; l < 4; l++) { double down = X[2 * l + 1] < 0 ? 1.0 : 0.0;"
                    " push += down * V(mu) * (X[8 + 2 * l] < 0 ? -X[8 + 2 * l] : 0); }"
                    " DX[16] = 1000.0 * 14.3 * push / 4.0;",
        outputs="for (int i = 0; i < 8; i++) { VEC(tip_deflection, i + 1) = X[i]; VEC(tip_velocity, i + 1) = X[8 + i]; }"
                " for (int l = 0; l < 4; l++) { VEC(leg_x, l + 1) = -14.3 * X[2 * l];"
                " VEC(foot_x, l + 1) = X[16] + VEC(leg_x, l + 1); }"
                " V(com_x) = X[16]; V(com_z) = 12.0 + 13.0 * X[1];",
    )


def mocap_fmu(out_dir: Path, model_id="mocap") -> Path:
    """Sample and hold: the outputs are the inputs sampled at the start of each communication step."""
    variables = [
        *vec("leg_x", 4, "input", "mm", 0.0),
        *vec("mocap_leg_x", 4, "output", "mm", deps=[]),
        *vec("held", 4, "local", "mm", 0.0),
    ]
    return build_test_fmu(
        out_dir, model_id, variables,
        outputs="for (int l = 1; l <= 4; l++) VEC(mocap_leg_x, l) = VEC(held, l);",
        discrete="for (int l = 1; l <= 4; l++) VEC(held, l) = VEC(leg_x, l);",
    )


def gain_fmu(out_dir: Path, model_id="gain", unit="mm", fmi=2, feedthrough=True, input_start=0.0) -> Path:
    """y = k u, with direct feedthrough (declared in ModelStructure) unless feedthrough=False."""
    variables = [
        Var("u", "input", unit, input_start),
        Var("y", "output", unit, deps=["u"] if feedthrough else []),
        Var("k", "parameter", "1", 2.0),
        Var("offset", "parameter", unit, 0.0),
    ]
    return build_test_fmu(out_dir, model_id, variables, fmi=fmi, interfaces=("cs",),
                          outputs="V(y) = V(k) * V(u) + V(offset);")


def ramp_fmu(out_dir: Path, model_id="ramp", unit="mm", fmi=2) -> Path:
    """y = slope t: a source with no inputs."""
    variables = [Var("y", "output", unit, deps=[]), Var("slope", "parameter", unit, 1.0)]
    return build_test_fmu(out_dir, model_id, variables, fmi=fmi, interfaces=("cs",), outputs="V(y) = V(slope) * TIME;")


def integrator_fmu(out_dir: Path, model_id="integrator", unit="mm") -> Path:
    """x' = u (an ME-capable FMU with one state)."""
    variables = [Var("u", "input", unit, 0.0), Var("x", "output", unit, deps=[]), Var("x0", "parameter", unit, 0.0)]
    return build_test_fmu(out_dir, model_id, variables, n_states=1, init="X[0] = V(x0);",
                          derivatives="DX[0] = V(u);", outputs="V(x) = X[0];")


@pytest.fixture(scope="session")
def test_fmus(tmp_path_factory):
    """All test FMUs, built once per session: name -> path."""
    d = tmp_path_factory.mktemp("fmus")
    return {
        "circuit": circuit_fmu(d),
        "circuit_si": circuit_fmu(d, "circuit_si", current_unit="A"),
        "controller": controller_fmu(d),
        "controller_ft": controller_fmu(d, "controller_ft", feedthrough=True),
        "mechanics": mechanics_fmu(d),
        "mocap": mocap_fmu(d),
        "gain": gain_fmu(d),
        "gain_m": gain_fmu(d, "gain_m", unit="m"),
        "gain_V": gain_fmu(d, "gain_V", unit="V"),
        "gain_nounit": gain_fmu(d, "gain_nounit", unit=None),
        "counter": build_test_fmu(d, "counter", [Var("u", "input", None, 0, type="Integer"),
                                                 Var("y", "output", "mm", deps=[])], interfaces=("cs",)),
        "gain3": gain_fmu(d, "gain3", fmi=3),
        "ramp": ramp_fmu(d),
        "ramp3": ramp_fmu(d, "ramp3", fmi=3),
        "integrator": integrator_fmu(d),
        "piezo_si": piezo_si_fmu(d),
    }


def piezo_si_fmu(out_dir: Path, model_id="piezo_si") -> Path:
    """A third-party lumped piezo circuit (paper eq. 18) with the piezo_drive ports in plain SI:
    (u_sig - u_act)/Rs = zeta C du_act/dt + u_act/R + i_m, i_m = v/X; i_shunt in A, C in F, R and
    Rs in Ohm. Integrated exactly over each step for the held inputs (the circuit is linear), so
    its stiffness (Rs zeta C ~ 14 us) needs no substeps. Like ours, its outputs describe the end of
    the last step (the shunt current of the drive that was held), so they have no feedthrough."""
    variables = [
        *vec("u_sig", 8, "input", "V", 112.5),
        *vec("tip_velocity", 8, "input", "m/s", 0.0),
        *vec("u_act", 8, "output", "V", deps=[]),
        *vec("i_shunt", 8, "output", "A", deps=[]),
        *vec("state", 8, "local", "V", 112.5),
        *vec("held", 8, "local", "V", 112.5),
        Var("C", "parameter", "F", 15e-9),
        Var("R", "parameter", "Ohm", 50e6),
        Var("zeta", "parameter", "1", 0.95),
        Var("Rs", "parameter", "Ohm", 1000.0),
        Var("X_swing", "parameter", "m/s/A", 140.0),
        Var("X_lift", "parameter", "m/s/A", 120.0),
    ]
    return build_test_fmu(
        out_dir, model_id, variables,
        init="for (int i = 1; i <= 8; i++) { VEC(held, i) = VEC(u_sig, i);"
             " VEC(state, i) = VEC(u_sig, i) * V(R) / (V(R) + V(Rs)); }",  # DC equilibrium
        discrete="double g = 1 / V(Rs) + 1 / V(R), a = g / (V(zeta) * V(C));"
                 " for (int i = 1; i <= 8; i++) { double xg = (i % 2) ? V(X_swing) : V(X_lift);"
                 " double uinf = (VEC(u_sig, i) / V(Rs) - VEC(tip_velocity, i) / xg) / g;"
                 " VEC(held, i) = VEC(u_sig, i);"
                 " VEC(state, i) = uinf + (VEC(state, i) - uinf) * exp(-a * h); }",
        outputs="for (int i = 1; i <= 8; i++) { VEC(u_act, i) = VEC(state, i);"
                " VEC(i_shunt, i) = (VEC(held, i) - VEC(state, i)) / V(Rs); }",
    )


# the toy loop's signal flow (toy_loop_toml; scenarios that vary the loop's other keys reuse it)
TOY_LOOP_CONNECTIONS = '''[[connections]]
from = "controller.u_sig"
to = "piezo_drive.u_sig"
[[connections]]
from = "piezo_drive.u_act"
to = "mechanics.u_act"
[[connections]]
from = "mechanics.tip_velocity"
to = "piezo_drive.tip_velocity"
[[connections]]
from = "mechanics.leg_x"
to = "mocap.leg_x"
[[connections]]
from = "mocap.mocap_leg_x"
to = "controller.leg_est_x"
'''


def toy_loop_toml(fmus: dict, *, circuit: str = "circuit", cycles: float = 5, extra: str = "", name: str = "toy",
                  circuit_lines: str = "") -> str:
    """The toy HAMR loop: controller -> circuit -> mechanics -> (tip velocity back to the circuit),
    mechanics -> mocap (2 ms) -> controller. `circuit` picks the FMU in the piezo_drive role."""
    return f'''
name = "{name}"
duration_cycles = {cycles}
[plan]
frequency_hz = 10
[fmus.controller]
fmu = "{fmus['controller']}"
[fmus.piezo_drive]
fmu = "{fmus[circuit]}"
{circuit_lines}
[fmus.mechanics]
fmu = "{fmus['mechanics']}"
[fmus.mocap]
fmu = "{fmus['mocap']}"
step = 0.002
{TOY_LOOP_CONNECTIONS}{extra}
'''


def write(path: Path, text: str) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(text)
    return path
