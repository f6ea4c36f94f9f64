"""The one error a scenario file can raise: where (file, line, key path) and what was expected."""

from __future__ import annotations


class ScenarioError(ValueError):
    """A scenario is wrong. `key` is the path of the offending key (e.g. `steps[2].duration`)."""

    def __init__(self, key: str, message: str, source: str = "<scenario>", line: int | None = None) -> None:
        self.key = key
        self.message = message
        self.source = source
        self.line = line
        super().__init__(self._text())

    def _text(self) -> str:
        where = self.source if self.line is None else f"{self.source}:{self.line}"
        return f"{where}: {self.key}: {self.message}" if self.key else f"{where}: {self.message}"

    def located(self, source: str, line: int | None) -> ScenarioError:
        """The same error, told where it is in a file."""
        return ScenarioError(self.key, self.message, source, line)
