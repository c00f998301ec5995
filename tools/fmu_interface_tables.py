"""Print the FMU interface tables of docs/fmu-interfaces.md (markdown) from the built FMUs' modelDescriptions.

Run from the repository root after `flexarm build`:  python tools/fmu_interface_tables.py [build/fmus]
Array elements are folded into one row per base name (``tau[i]``, ``delta[i,j]``).
"""
import re
import sys
from pathlib import Path

from fmpy import read_model_description

ORDER = {"input": 0, "output": 1, "parameter": 2, "calculatedParameter": 3, "local": 4}


def _template(descriptions, index_names):
    """Description with the 1-based indices that vary between elements replaced by i, j.

    ``descriptions`` are those of the elements [1], [2] (rank 1) or [1,2], [2,1] (rank 2); a token that
    reads 1 in the first and 2 in the second is index i, the reverse is index j.
    """
    first, second = (re.split(r"(\d+)", d) for d in descriptions)
    out = []
    for a, b in zip(first, second):
        out.append(index_names.get((a, b), a))
    return "".join(out)


def folded_rows(model_description):
    by_name = {v.name: v for v in model_description.modelVariables}
    rows = {}
    for v in model_description.modelVariables:
        match = re.match(r"^(\w+)(?:\[(.*)\])?$", v.name)
        base, index = match.group(1), match.group(2)
        rank = len(index.split(",")) if index else 0
        name = base + {0: "", 1: "[i]", 2: "[i,j]"}[rank]
        if name in rows:
            continue
        description = v.description or ""
        if rank == 1 and f"{base}[2]" in by_name:
            description = _template([by_name[f"{base}[1]"].description, by_name[f"{base}[2]"].description],
                                    {("1", "2"): "i"})
        elif rank == 2:
            description = _template([by_name[f"{base}[1,2]"].description, by_name[f"{base}[2,1]"].description],
                                    {("1", "2"): "i", ("2", "1"): "j"})
        rows[name] = (ORDER[v.causality], v.causality, name, v.type, v.unit or "", v.start or "",
                      description.replace("|", "\\|"))
    return sorted(rows.values())


def main(fmu_dir="build/fmus"):
    for fmu in sorted(Path(fmu_dir).glob("*.fmu")):
        md = read_model_description(str(fmu))
        print(f"#### {fmu.name}\n\n{md.description}\n")
        print("| causality | variable | type | unit | start | meaning |\n|---|---|---|---|---|---|")
        for _, causality, name, kind, unit, start, description in folded_rows(md):
            print(f"| {causality} | `{name}` | {kind} | {unit} | {start} | {description} |")
        print()


if __name__ == "__main__":
    main(*sys.argv[1:])
