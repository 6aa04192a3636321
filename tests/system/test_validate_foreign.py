"""`dropfoot validate` on FMUs that follow FMI 2.0 but not our house style: they pass, with
warnings that name what they lack.

The FMUs are built here from scratch, as another tool would export them: a small C library
(compiled with gcc against the FMI 2.0 headers that fmpy ships) and a minimal
modelDescription.xml without units, descriptions, version or DefaultExperiment, zipped with
the library in binaries/linux64/. The same library serves two model descriptions: an
integrator (``y' = k u``) and a third-party controller with the variables of our controller
contract, whose commands stay constant.
"""
from __future__ import annotations

import argparse
import sys
import zipfile
from pathlib import Path

import pytest
from fmu_harness import compile_c

from dropfoot.cli.validate import add_parser
from dropfoot.system.contracts import CONTRACTS
from dropfoot.system.validate import ERROR, WARNING, validate

pytestmark = pytest.mark.skipif(not sys.platform.startswith("linux"),
                                reason="the test FMUs are built for linux64 only")

GUID = "{8c4e810f-3df3-4a00-8276-176fa3c9f000}"
MODEL_IDENTIFIER = "foreign"

# Value references 0, 1, 2 are the integrator's u, y and k; the others only hold their values.
# START_VALUES becomes the start values of both model descriptions (see _start_values).
C_SOURCE = r"""
#include <stdlib.h>
#include <string.h>
#include "fmi2Functions.h"

#define N_REALS 32
enum { U = 0, Y = 1, K = 2 };

typedef struct { fmi2Real r[N_REALS]; } Model;
static const fmi2Real START[N_REALS] = START_VALUES;

static fmi2Status reject(void) { return fmi2Error; }

const char* fmi2GetTypesPlatform(void) { return fmi2TypesPlatform; }
const char* fmi2GetVersion(void) { return fmi2Version; }

fmi2Status fmi2SetDebugLogging(fmi2Component c, fmi2Boolean on, size_t n,
                               const fmi2String categories[]) {
    (void)c; (void)on; (void)n; (void)categories; return fmi2OK;
}

fmi2Component fmi2Instantiate(fmi2String name, fmi2Type type, fmi2String guid,
                              fmi2String resources, const fmi2CallbackFunctions* functions,
                              fmi2Boolean visible, fmi2Boolean loggingOn) {
    (void)name; (void)resources; (void)functions; (void)visible; (void)loggingOn;
    if (type != fmi2CoSimulation || strcmp(guid, "GUID") != 0) return NULL;
    Model* m = malloc(sizeof(Model));
    if (m) memcpy(m->r, START, sizeof(START));
    return m;
}

void fmi2FreeInstance(fmi2Component c) { free(c); }

fmi2Status fmi2SetupExperiment(fmi2Component c, fmi2Boolean toleranceDefined,
                               fmi2Real tolerance, fmi2Real startTime,
                               fmi2Boolean stopTimeDefined, fmi2Real stopTime) {
    (void)c; (void)toleranceDefined; (void)tolerance; (void)startTime;
    (void)stopTimeDefined; (void)stopTime; return fmi2OK;
}

fmi2Status fmi2EnterInitializationMode(fmi2Component c) { (void)c; return fmi2OK; }
fmi2Status fmi2ExitInitializationMode(fmi2Component c) { (void)c; return fmi2OK; }
fmi2Status fmi2Terminate(fmi2Component c) { (void)c; return fmi2OK; }

fmi2Status fmi2Reset(fmi2Component c) {
    memcpy(((Model*)c)->r, START, sizeof(START)); return fmi2OK;
}

fmi2Status fmi2GetReal(fmi2Component c, const fmi2ValueReference vr[], size_t n,
                       fmi2Real value[]) {
    Model* m = (Model*)c;
    for (size_t i = 0; i < n; i++) {
        if (vr[i] >= N_REALS) return fmi2Error;
        value[i] = m->r[vr[i]];
    }
    return fmi2OK;
}

fmi2Status fmi2SetReal(fmi2Component c, const fmi2ValueReference vr[], size_t n,
                       const fmi2Real value[]) {
    Model* m = (Model*)c;
    for (size_t i = 0; i < n; i++) {
        if (vr[i] >= N_REALS) return fmi2Error;
        m->r[vr[i]] = value[i];
    }
    return fmi2OK;
}

fmi2Status fmi2DoStep(fmi2Component c, fmi2Real t, fmi2Real h, fmi2Boolean noSetPrior) {
    Model* m = (Model*)c;
    (void)t; (void)noSetPrior;
    m->r[Y] += m->r[K] * m->r[U] * h;
    return fmi2OK;
}

/* What this model does not offer (canGetAndSetFMUstate etc. are false). */
#define NO_VALUES(function, type) \
    fmi2Status function(fmi2Component c, const fmi2ValueReference vr[], size_t n, type v[]) { \
        (void)c; (void)vr; (void)v; return n ? reject() : fmi2OK; \
    }
NO_VALUES(fmi2GetInteger, fmi2Integer)
NO_VALUES(fmi2GetBoolean, fmi2Boolean)
NO_VALUES(fmi2GetString, fmi2String)
NO_VALUES(fmi2SetInteger, const fmi2Integer)
NO_VALUES(fmi2SetBoolean, const fmi2Boolean)
NO_VALUES(fmi2SetString, const fmi2String)

fmi2Status fmi2GetFMUstate(fmi2Component c, fmi2FMUstate* s) { (void)c; (void)s; return reject(); }
fmi2Status fmi2SetFMUstate(fmi2Component c, fmi2FMUstate s) { (void)c; (void)s; return reject(); }
fmi2Status fmi2FreeFMUstate(fmi2Component c, fmi2FMUstate* s) { (void)c; (void)s; return reject(); }
fmi2Status fmi2SerializedFMUstateSize(fmi2Component c, fmi2FMUstate s, size_t* n) {
    (void)c; (void)s; (void)n; return reject();
}
fmi2Status fmi2SerializeFMUstate(fmi2Component c, fmi2FMUstate s, fmi2Byte b[], size_t n) {
    (void)c; (void)s; (void)b; (void)n; return reject();
}
fmi2Status fmi2DeSerializeFMUstate(fmi2Component c, const fmi2Byte b[], size_t n,
                                   fmi2FMUstate* s) {
    (void)c; (void)b; (void)n; (void)s; return reject();
}
fmi2Status fmi2GetDirectionalDerivative(fmi2Component c, const fmi2ValueReference u[], size_t nu,
                                        const fmi2ValueReference z[], size_t nz,
                                        const fmi2Real du[], fmi2Real dz[]) {
    (void)c; (void)u; (void)nu; (void)z; (void)nz; (void)du; (void)dz; return reject();
}
fmi2Status fmi2SetRealInputDerivatives(fmi2Component c, const fmi2ValueReference vr[], size_t n,
                                       const fmi2Integer order[], const fmi2Real v[]) {
    (void)c; (void)vr; (void)n; (void)order; (void)v; return reject();
}
fmi2Status fmi2GetRealOutputDerivatives(fmi2Component c, const fmi2ValueReference vr[], size_t n,
                                        const fmi2Integer order[], fmi2Real v[]) {
    (void)c; (void)vr; (void)n; (void)order; (void)v; return reject();
}
fmi2Status fmi2CancelStep(fmi2Component c) { (void)c; return reject(); }
fmi2Status fmi2GetStatus(fmi2Component c, const fmi2StatusKind k, fmi2Status* v) {
    (void)c; (void)k; (void)v; return reject();
}
fmi2Status fmi2GetRealStatus(fmi2Component c, const fmi2StatusKind k, fmi2Real* v) {
    (void)c; (void)k; (void)v; return reject();
}
fmi2Status fmi2GetIntegerStatus(fmi2Component c, const fmi2StatusKind k, fmi2Integer* v) {
    (void)c; (void)k; (void)v; return reject();
}
fmi2Status fmi2GetBooleanStatus(fmi2Component c, const fmi2StatusKind k, fmi2Boolean* v) {
    (void)c; (void)k; (void)v; return reject();
}
fmi2Status fmi2GetStringStatus(fmi2Component c, const fmi2StatusKind k, fmi2String* v) {
    (void)c; (void)k; (void)v; return reject();
}
"""


def _model_description(model_name: str, variables: list[tuple[str, int, str, str]]) -> str:
    """A minimal FMI 2.0 co-simulation model description: no units, descriptions, version or
    DefaultExperiment. ``variables``: ``(name, valueReference, causality, start)``; an output
    has no start (initial="calculated", listed in Outputs and InitialUnknowns)."""
    lines, outputs = [], []
    for index, (name, vr, causality, start) in enumerate(variables, start=1):
        variability = "fixed" if causality == "parameter" else "continuous"
        real = f'<Real start="{start}"/>' if start else "<Real/>"
        lines.append(f'    <ScalarVariable name="{name}" valueReference="{vr}" '
                     f'causality="{causality}" variability="{variability}">{real}'
                     f'</ScalarVariable>')
        if causality == "output":
            outputs.append(f'      <Unknown index="{index}" dependencies="" '
                           f'dependenciesKind=""/>')
    initial = [line.replace(' dependencies="" dependenciesKind=""', "") for line in outputs]
    return "\n".join([
        '<?xml version="1.0" encoding="UTF-8"?>',
        f'<fmiModelDescription fmiVersion="2.0" modelName="{model_name}" guid="{GUID}" '
        f'generationTool="a C compiler" variableNamingConvention="structured" '
        f'numberOfEventIndicators="0">',
        f'  <CoSimulation modelIdentifier="{MODEL_IDENTIFIER}" '
        f'canHandleVariableCommunicationStepSize="true"/>',
        "  <ModelVariables>", *lines, "  </ModelVariables>",
        "  <ModelStructure>",
        "    <Outputs>", *outputs, "    </Outputs>",
        "    <InitialUnknowns>", *initial, "    </InitialUnknowns>",
        "  </ModelStructure>",
        "</fmiModelDescription>", ""])


INTEGRATOR = [("u", 0, "input", "1.0"), ("y", 1, "output", ""), ("k", 2, "parameter", "2.0")]
STARTS = {"input": "0.0", "output": "", "parameter": "1.0"}
THIRD_PARTY_CONTROLLER = [(name, vr, causality, STARTS[causality]) for vr, (name, (causality, _))
                          in enumerate(CONTRACTS["controller"].required.items(), start=3)]


def _c_source() -> str:
    """:data:`C_SOURCE` with the GUID and the start values of both model descriptions (an
    output starts at 0)."""
    starts = ["0.0"] * 32
    for _, vr, _, start in INTEGRATOR + THIRD_PARTY_CONTROLLER:
        starts[vr] = start or "0.0"
    return (C_SOURCE.replace('"GUID"', f'"{GUID}"')
            .replace("START_VALUES", "{" + ", ".join(starts) + "}"))


@pytest.fixture(scope="module")
def library(tmp_path_factory) -> Path:
    """The C library, compiled with gcc against fmpy's FMI 2.0 headers."""
    folder = tmp_path_factory.mktemp("foreign_c")
    source = folder / "foreign.c"
    source.write_text(_c_source())
    out = folder / f"{MODEL_IDENTIFIER}.so"
    return compile_c(source, out, shared=True)


def _fmu(library: Path, path: Path, model_name: str, variables) -> Path:
    with zipfile.ZipFile(path, "w", zipfile.ZIP_DEFLATED) as zf:
        zf.writestr("modelDescription.xml", _model_description(model_name, variables))
        zf.write(library, f"binaries/linux64/{MODEL_IDENTIFIER}.so")
    return path


@pytest.fixture
def integrator(library, tmp_path) -> Path:
    return _fmu(library, tmp_path / "integrator.fmu", "Integrator", INTEGRATOR)


@pytest.fixture
def their_controller(library, tmp_path) -> Path:
    return _fmu(library, tmp_path / "their_controller.fmu", "TheirController",
                THIRD_PARTY_CONTROLLER)


def _run(capsys, *argv: str) -> tuple[int, list[str]]:
    """``dropfoot validate ARGV``: its exit code and the lines it printed."""
    parser = argparse.ArgumentParser(prog="dropfoot")
    add_parser(parser.add_subparsers(dest="command"))
    args = parser.parse_args(["validate", *argv])
    code = args.func(args)
    return code, capsys.readouterr().out.splitlines()


def test_the_foreign_fmu_is_a_working_fmi2_fmu(integrator):
    """It runs in fmpy: y(1 s) = k u t = 2 from y(0) = 0."""
    from fmpy import simulate_fmu

    result = simulate_fmu(str(integrator), stop_time=1.0, output_interval=0.01, output=["y"])
    assert result["y"][-1] == pytest.approx(2.0)


def test_a_foreign_fmu_passes_with_warnings_only(integrator, capsys):
    """Exit 0; one warning per missing unit and description, and for version,
    DefaultExperiment and the role no one can tell; no error."""
    report = validate(integrator)
    assert report.ok and report.errors == []
    assert sorted({p.check for p in report.warnings}) == [
        "default_experiment", "description", "role", "unit", "version"]

    code, out = _run(capsys, str(integrator))
    assert code == 0
    assert all(line.startswith("integrator.fmu: warning: ") for line in out[:-1])
    for name in ("u", "y", "k"):
        assert f"integrator.fmu: warning: variable '{name}' has no unit: expected a unit " \
               f"attribute defined in UnitDefinitions" in out
        assert f"integrator.fmu: warning: variable '{name}' has no description: expected a " \
               f"description attribute saying what it is" in out
    assert out[-1] == ("integrator.fmu: OK with 9 warning(s): checked the FMI rules only "
                       "(role unknown)")


def test_strict_turns_the_warnings_into_a_failure(integrator, capsys):
    code, out = _run(capsys, str(integrator), "--strict")
    assert code == 1
    assert out[-1].startswith("integrator.fmu: FAILED, 0 error(s), 9 warning(s) (--strict)")


def test_a_third_party_controller_without_units_passes_as_controller(their_controller, capsys):
    """`--as controller`: every contract variable is there with its causality; undeclared
    units cannot disagree with the contract, so only warnings, each naming the contract's
    unit."""
    report = validate(their_controller, role="controller")
    assert report.ok
    assert {p.check for p in report.warnings} == {"version", "default_experiment",
                                                  "description", "unit"}
    code, out = _run(capsys, str(their_controller), "--as", "controller")
    assert code == 0
    assert ("their_controller.fmu: warning: variable 'theta' has no unit: expected a unit "
            "attribute ('rad' in the controller contract) defined in UnitDefinitions") in out
    assert out[-1].startswith("their_controller.fmu: OK with ")
    assert out[-1].endswith("controller contract (role controller, given with --as)")


def test_without_as_the_controller_role_is_inferred_from_its_variables(their_controller):
    report = validate(their_controller)
    assert (report.role, report.role_origin) == ("controller", "its variables match that contract")
    assert report.ok


def test_the_same_controller_claimed_as_a_muscle_fails(their_controller, capsys):
    report = validate(their_controller, role="muscle")
    assert {p.check for p in report.errors} == {"contract"}
    assert all(p.severity == WARNING for p in report.problems if p.check != "contract")
    code, out = _run(capsys, str(their_controller), "--as", "muscle")
    assert code == 1
    assert (f"their_controller.fmu: {ERROR}: muscle contract: missing output 'torque' [N.m]"
            in out)
