"""Reading scenario files: TOML text to a checked Scenario, with the line of any mistake.

tomllib reports lines only for syntax errors, so for a key that is wrong the line is found by
scanning the text: table headers (`[a.b]`, `[[steps]]` counted per array) and `key =` lines give a
map from key paths to lines; a path not in the map falls back to its nearest ancestor that is.
"""

from __future__ import annotations

import re
import sys
from pathlib import Path

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover - Python 3.10
    import tomli as tomllib

from scenarios.errors import ScenarioError
from scenarios.spec import Scenario

_HEADER = re.compile(r"^\s*(\[\[?)\s*([^\]]+?)\s*\]\]?\s*(#.*)?$")
_KEY = re.compile(
    r"^\s*((?:[A-Za-z0-9_\-]+|\"[^\"]*\"|'[^']*')(?:\s*\.\s*(?:[A-Za-z0-9_\-]+|\"[^\"]*\"|'[^']*'))*)"
    r"\s*="
)


def _split_key(text: str) -> list[str]:
    return [
        part.strip().strip("\"'") for part in re.split(r"\.(?=(?:[^\"']*[\"'][^\"']*[\"'])*[^\"']*$)", text)
    ]


def key_lines(text: str) -> dict[str, int]:
    """Key path (`tether.stiffness`, `steps[2].duration`) -> 1-based line where it is written."""
    lines: dict[str, int] = {}
    counts: dict[str, int] = {}
    current = ""
    depth = 0  # inside a multi-line array or inline table: keys there belong to its parent
    for number, line in enumerate(text.splitlines(), start=1):
        stripped = line.split("#", 1)[0] if '"' not in line and "'" not in line else line
        if depth == 0:
            header = _HEADER.match(line)
            if header:
                # A table inside an array of tables belongs to its latest element:
                # [[vehicles.steps]] after the second [[vehicles]] is vehicles[1].steps[k].
                parts = _split_key(header.group(2))
                name = ""
                for k, part in enumerate(parts):
                    name = f"{name}.{part}" if name else part
                    opens_new_element = k == len(parts) - 1 and header.group(1) == "[["
                    if name in counts and not opens_new_element:
                        name = f"{name}[{counts[name] - 1}]"
                if header.group(1) == "[[":
                    index = counts.get(name, 0)
                    counts[name] = index + 1
                    current = f"{name}[{index}]"
                    lines.setdefault(name, number)  # the array itself: where its first element starts
                else:
                    current = name
                lines.setdefault(current, number)
                continue
            key = _KEY.match(line)
            if key:
                path = ".".join(_split_key(key.group(1)))
                full = f"{current}.{path}" if current else path
                lines.setdefault(full, number)
        depth += stripped.count("[") + stripped.count("{") - stripped.count("]") - stripped.count("}")
        if _HEADER.match(line) and depth:  # a header line balances itself
            depth = 0
        depth = max(depth, 0)
    return lines


def line_of(text: str, key: str) -> int | None:
    """The line of `key`, or of its nearest written ancestor; None if nothing matches."""
    lines = key_lines(text)
    path = key
    while path:
        if path in lines:
            return lines[path]
        cut = max(path.rfind("."), path.rfind("["))
        path = path[:cut] if cut > 0 else ""
    return None


def parse(text: str, source: str = "<text>") -> Scenario:
    """A scenario from TOML text (ScenarioError with the line of the culprit)."""
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        match = re.search(r"line (\d+)", str(exc))
        raise ScenarioError(
            "", f"not valid TOML: {exc}", source, int(match.group(1)) if match else None
        ) from None
    try:
        return Scenario.from_dict(data, source)
    except ScenarioError as exc:
        raise exc.located(source, line_of(text, exc.key) if exc.key else None) from None


def load(path: str | Path) -> Scenario:
    """Read and check a scenario file."""
    source = str(path)
    try:
        text = Path(path).read_text(encoding="utf-8")
    except FileNotFoundError:
        raise ScenarioError("", "file not found", source) from None
    except (OSError, UnicodeDecodeError) as exc:
        raise ScenarioError("", f"cannot read: {exc}", source) from None
    return parse(text, source)
