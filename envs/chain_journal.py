"""A journal of finished evaluation chains, so that a killed evaluation continues where it stopped.

``evaluate.py --json OUT`` keeps ``OUT.partial`` beside its result: one JSON line of the evaluation's settings,
then one line per finished chain, appended and fsynced as each chain ends. Rerun with the same settings, it takes
those chains from the journal and runs the rest; the complete table is then written to ``OUT`` atomically and the
journal removed. A chain's result depends only on the chain (the env resets its physics, the policy reseeds), so
the table is the one an uninterrupted run gives. A last line torn by a kill is ignored (that chain runs again). A
journal made with other settings is refused, never mixed in or overwritten.
"""

from __future__ import annotations

import dataclasses
import json
import os
from pathlib import Path

from envs.evaluation import ChainResult
from envs.files import atomic_write_bytes


class ChainJournal:
    def __init__(self, path, settings: dict):
        self.path, self.settings = Path(path), json.loads(json.dumps(settings))  # as JSON would give it back
        self.finished: dict[int, ChainResult] = {}
        if self.path.exists():
            self._read()
        else:
            self._append(self.path, {"settings": self.settings}, mode="w")

    def _read(self) -> None:
        text = self.path.read_text()
        lines = text.splitlines()
        try:
            header = json.loads(lines[0]) if lines else {}
        except json.JSONDecodeError:
            header = {}
        if header.get("settings") != self.settings:
            raise ValueError(f"{self.path} holds chains of an evaluation with other settings "
                             f"({header.get('settings')}); delete it, or write to another --json")
        for line in lines[1:]:
            try:
                result = ChainResult(**json.loads(line))
            except (json.JSONDecodeError, TypeError):
                continue  # torn by a kill while it was written: that chain runs again
            result.tasks = tuple(result.tasks)
            self.finished[int(result.chain_id)] = result
        if not text.endswith("\n"):  # drop the torn tail, so that new lines start whole
            records = [{"settings": self.settings}, *map(dataclasses.asdict, self.finished.values())]
            atomic_write_bytes(self.path, "".join(json.dumps(r) + "\n" for r in records).encode())

    @staticmethod
    def _append(path: Path, record: dict, mode: str = "a") -> None:
        with open(path, mode) as f:
            f.write(json.dumps(record) + "\n")
            f.flush()
            os.fsync(f.fileno())

    def add(self, result: ChainResult) -> None:
        self._append(self.path, dataclasses.asdict(result))
        self.finished[int(result.chain_id)] = result

    def remove(self) -> None:
        self.path.unlink(missing_ok=True)
