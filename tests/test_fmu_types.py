"""Every FMI 2.0 variable type as a port of FMUBlock: a small C FMU (tests/data/fmu_types.c)
built here with the system C compiler, run by the Python master against fmpy's
simulate_fmu at the same communication step, bit for bit for every output type."""

from __future__ import annotations

import os
import subprocess
import zipfile
from pathlib import Path

import fmpy
import numpy as np
import pytest
from conftest import require_program

from cosim import Cast, Constant, Diagram, DiagramError, Master
from cosim.core.fmu_block import FMUBlock
from cosim.engine import EngineUnavailable

SOURCE = Path(__file__).parent / "data" / "fmu_types.c"
H = 0.1

VARIABLES = """\
    <ScalarVariable name="real_in" valueReference="0" causality="input" variability="continuous">
      <Real start="0"/></ScalarVariable>
    <ScalarVariable name="real_out" valueReference="1" causality="output" variability="continuous">
      <Real/></ScalarVariable>
    <ScalarVariable name="int_in" valueReference="2" causality="input" variability="discrete">
      <Integer start="0"/></ScalarVariable>
    <ScalarVariable name="int_out" valueReference="3" causality="output" variability="discrete">
      <Integer/></ScalarVariable>
    <ScalarVariable name="bool_in" valueReference="4" causality="input" variability="discrete">
      <Boolean start="false"/></ScalarVariable>
    <ScalarVariable name="bool_out" valueReference="5" causality="output" variability="discrete">
      <Boolean/></ScalarVariable>
    <ScalarVariable name="counter" valueReference="6" causality="output" variability="discrete">
      <Integer/></ScalarVariable>
    <ScalarVariable name="phase" valueReference="7" causality="output" variability="discrete">
      <Enumeration declaredType="Phase"/></ScalarVariable>
    <ScalarVariable name="label" valueReference="8" causality="output" variability="discrete">
      <String/></ScalarVariable>
"""

STRUCTURE = """\
      <Unknown index="2" dependencies="1"/>
      <Unknown index="4" dependencies="3"/>
      <Unknown index="6" dependencies="5"/>
      <Unknown index="7" dependencies=""/>
      <Unknown index="8" dependencies=""/>
      <Unknown index="9" dependencies=""/>
"""

DESCRIPTION = f"""<?xml version="1.0" encoding="UTF-8"?>
<fmiModelDescription fmiVersion="2.0" modelName="types" guid="{{types-0001}}"
    variableNamingConvention="structured" numberOfEventIndicators="0">
  <CoSimulation modelIdentifier="types" canHandleVariableCommunicationStepSize="true"/>
  <TypeDefinitions>
    <SimpleType name="Phase">
      <Enumeration><Item name="even" value="1"/><Item name="odd" value="2"/></Enumeration>
    </SimpleType>
  </TypeDefinitions>
  <ModelVariables>
{VARIABLES}  </ModelVariables>
  <ModelStructure>
    <Outputs>
{STRUCTURE}    </Outputs>
    <InitialUnknowns>
{STRUCTURE}    </InitialUnknowns>
  </ModelStructure>
</fmiModelDescription>
"""


@pytest.fixture(scope="module")
def types_fmu(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The test FMU, compiled from its C source and packed with its description."""
    cc = require_program(os.environ.get("CC", "cc"), "gcc")
    work = tmp_path_factory.mktemp("fmu_types")
    lib = work / "types.so"
    headers = Path(fmpy.__file__).parent / "c-code"
    subprocess.run([cc, "-shared", "-fPIC", "-Wall", "-Wextra", "-Werror", f"-I{headers}",
                    str(SOURCE), "-o", str(lib)], check=True)
    path = work / "types.fmu"
    with zipfile.ZipFile(path, "w") as z:
        z.writestr("modelDescription.xml", DESCRIPTION)
        z.write(lib, "binaries/linux64/types.so")
    return path


def diagram(fmu: Path, int_source: float | None = 7.9) -> Diagram:
    """The FMU driven by constants of each input's type (the integer through a Cast)."""
    d = Diagram()
    d.add(FMUBlock(fmu, name="types", unconnected=("label",)),
          Constant(1.25, name="r"), Constant(True, name="b", dtype=bool),
          Constant(int_source, name="i"), Cast("to_int", 1, "int32"))
    d.connect("r.y", "types.real_in")
    d.connect("b.y", "types.bool_in")
    d.connect("i.y", "to_int.u")
    d.connect("to_int.y", "types.int_in")
    return d


def test_ports_carry_their_fmi_types(types_fmu: Path) -> None:
    blk = FMUBlock(types_fmu, name="types", unconnected=("label",))
    ins = {p.name: p.dtype for p in blk.input_ports}
    outs = {p.name: p.dtype for p in blk.output_ports}
    assert ins == {"real_in": np.float64, "int_in": np.int32, "bool_in": np.bool_}
    assert outs == {"real_out": np.float64, "int_out": np.int32, "bool_out": np.bool_,
                    "counter": np.int32, "phase": np.int32}


def test_every_type_equals_fmpy_bit_for_bit(types_fmu: Path) -> None:
    t_end = 1.0
    res = Master(diagram(types_fmu), H).run(t_end)
    assert res.engine == "python"
    signals = np.zeros(2, dtype=[("time", np.float64), ("real_in", np.float64),
                                 ("int_in", np.int32), ("bool_in", np.bool_)])
    signals["time"] = [0.0, t_end]
    signals["real_in"] = 1.25
    signals["int_in"] = 7
    signals["bool_in"] = True
    outputs = ["real_out", "int_out", "bool_out", "counter", "phase"]
    ref = fmpy.simulate_fmu(str(types_fmu), stop_time=t_end, output_interval=H,
                            input=signals, output=outputs)
    assert np.array_equal(res.time, ref["time"])
    for name in outputs:
        got = res[f"types.{name}"][:, 0]
        assert got.dtype == ref[name].dtype and np.array_equal(got, ref[name]), name
    assert np.array_equal(res["types.counter"][:, 0], np.arange(11))  # the FMU stepped
    assert set(res["types.phase"][:, 0]) == {1.0, 2.0}


def test_native_engine_refused_naming_block_and_port(types_fmu: Path) -> None:
    with pytest.raises(EngineUnavailable) as e:
        Master(diagram(types_fmu), H, engine="native").run(0.2)
    assert str(e.value).startswith("block 'types': port 'int_in' is int32; the native "
                                   "engine exchanges float64 signals only")


def test_wrong_dtype_connection_is_one_line(types_fmu: Path) -> None:
    d = Diagram()
    d.add(FMUBlock(types_fmu, name="types", unconnected=("label",)),
          Constant(1.0, name="r"), Constant(True, name="b", dtype=bool),
          Constant(3.0, name="i"))
    d.connect("r.y", "types.real_in")
    d.connect("b.y", "types.bool_in")
    d.connect("i.y", "types.int_in")  # a float into an Integer input
    with pytest.raises(DiagramError) as e:
        d.validate()
    msg = str(e.value)
    assert "\n" not in msg
    assert "i.y is float64" in msg and "types.int_in is int32" in msg and "Cast" in msg


def test_string_variable_is_refused_in_one_line(types_fmu: Path) -> None:
    with pytest.raises(ValueError) as e:
        FMUBlock(types_fmu, name="types")
    msg = str(e.value)
    assert "\n" not in msg
    assert "'label'" in msg and "String" in msg and "block 'types'" in msg
    assert "unconnected" in msg


def test_failing_integer_call_names_block_variable_and_type(types_fmu: Path) -> None:
    from cosim import SimulationError

    with pytest.raises(SimulationError) as e:  # the FMU refuses a negative int_in
        Master(diagram(types_fmu, int_source=-2.0), H).run(0.2)
    msg = str(e.value)
    assert "types: fmi2SetInteger(int_in: Integer) failed" in msg
    assert "int_in = -2 is negative" in msg


def test_cast_rounds_toward_zero_and_refuses_nan() -> None:
    c = Cast("c", 3, "int32")
    y = c.outputs(0.0, {"u": np.array([2.9, -2.9, 0.0])})["y"]
    assert y.dtype == np.int32 and y.tolist() == [2, -2, 0]
    with pytest.raises(ValueError, match="block 'c'"):
        c.outputs(0.0, {"u": np.array([np.nan, 0.0, 1.0])})
    b = Cast("b", 2, bool, source="int32")
    assert b.outputs(0.0, {"u": np.array([0, 5], np.int32)})["y"].tolist() == [False, True]
    with pytest.raises(ValueError, match="not a signal type"):
        Cast("x", 1, "complex128")


def test_log_keeps_each_column_type(types_fmu: Path, tmp_path: Path) -> None:
    """In memory, streamed to Parquet and saved then loaded: int32 and bool columns stay
    int32 and bool, equal to the run's values."""
    from cosim.results.result import ParquetLog, Result

    res = Master(diagram(types_fmu), H).run(1.0)
    assert res["types.counter"].dtype == np.int32
    assert res["types.bool_out"].dtype == np.bool_
    assert res["types.real_out"].dtype == np.float64
    streamed = Master(diagram(types_fmu), H).run(
        1.0, log_to=ParquetLog(tmp_path / "log.parquet", chunk_rows=4))
    res.save(tmp_path / "saved", formats=("parquet",))
    loaded = Result.load(tmp_path / "saved", verify=False)
    import pyarrow.parquet as pq

    schema = pq.read_schema(tmp_path / "log.parquet")
    assert str(schema.field("types.counter[1]").type) == "int32"
    assert str(schema.field("types.bool_out[1]").type) == "bool"
    for other in (streamed, loaded):
        for key in res.signals:
            assert other[key].dtype == res[key].dtype, key
            assert np.array_equal(other[key], res[key]), key
