"""Write docs/scenario.md and docs/scenario.schema.json from the scenario schema (python docs/gen_scenario.py)."""

from pathlib import Path

from sensorless_ctrl.scenario_schema import describe_keys, json_schema_text

HERE = Path(__file__).parent

INTRO = """# Scenario files

A scenario file (TOML) describes one run completely: the robot, the true plant (masses,
payload, friction, noise, disturbance), the reference path, the observer, the controller and
how the run is scored. `sensorless-ctrl run FILE --out DIR` runs one; the paper's are in
`benchmarks/scenarios/`.

A file must name its `[robot]`, `[observer]` and `[controller]`; every other key has a
default. Keys are checked as the file is read: an unknown key, a value of the wrong type or
out of its range is refused with the key's full path, the value and what is allowed, e.g.

```text
plant.disturbance.1.joints = [0] is out of range: allowed is values >= 1 (joints it acts on, numbered from 1)
```

Values that depend on the robot (a list of one value per joint, a joint number, a reachable
path) are checked when the run is built, with the same kind of message.

## Schema for editors

The file's [JSON Schema](scenario.schema.json) (draft 2020-12) is generated from the same
models that validate files (`sensorless_ctrl.scenario_schema`), and printed by
`sensorless-ctrl schema`. An editor with a TOML language server completes and checks scenario
files against it: with Taplo (VS Code's *Even Better TOML*), put this on a file's first line:

```toml
#:schema ./scenario.schema.json
```

Defaults are read from the classes that use them (e.g. a pulse's width from
`sensorless_ctrl.plant.Pulse`), so this page, the schema and the API agree.

## From Python

```python
from sensorless_ctrl.scenario import load_scenario

scenario = load_scenario("benchmarks/scenarios/gentle_circle_super_twisting.toml")
scenario.spec.plant.noise.amplitude          # typed and immutable (pydantic models)
short = scenario.with_overrides({"duration_s": 1.0, "plant.payload.masses_kg": [0.0, 0.5, 0.2]})
result = short.run()                         # build the parts and simulate
print(short.metrics_of(result).iae)          # scored by the file's [metrics]
```

`scenario.data` is the same content as plain dictionaries and lists (as TOML holds it), and
`Scenario.from_dict` validates such a dictionary. An error is a
`sensorless_ctrl.errors.ScenarioError` whose `key`, `value` and `allowed` say what was refused.
"""


def page() -> str:
    """The text of docs/scenario.md."""
    parts = [INTRO, "## Every key", ""]
    section = None
    for row in describe_keys():
        head = row.key.rsplit(".", 1)[0] if "." in row.key else "(top level)"
        if head != section:
            section = head
            title = head if head.startswith("(") else f"`[{head}]`" if not head.startswith("[[") else f"`{head}`"
            parts += ["", f"### {title}", "", "| key | takes | default | allowed | meaning |", "|---|---|---|---|---|"]
        name = row.key.rsplit(".", 1)[-1]
        default = f"`{row.default}`" if row.default not in ("", "—") else ("required" if row.default == "" else "—")
        allowed = row.allowed.replace("|", "\\|")
        description = row.description.replace("|", "\\|")
        parts.append(f"| `{name}` | {row.takes} | {default} | {allowed} | {description} |")
    parts += [
        "",
        "A default of — means the robot's default path sets it (the paper's on the Catalyst;",
        "elsewhere a feasible one found in the workspace, see [Modelling](modelling.md)).",
        "",
    ]
    return "\n".join(parts)


def main() -> None:
    (HERE / "scenario.md").write_text(page(), encoding="utf-8")
    (HERE / "scenario.schema.json").write_text(json_schema_text(), encoding="utf-8")
    print(f"wrote {HERE / 'scenario.md'} and {HERE / 'scenario.schema.json'}")


if __name__ == "__main__":
    main()
