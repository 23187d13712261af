"""A run folder's ``scene.toml``: written once at render, read back as typed objects.

``scene.toml`` is the folder's identity, like a signac state point.  Its tables:

* ``[run]``: name, scene id (``id``: the inputs), deck id (``deck_id``: inputs, drumlig version
  and templates, see :func:`drumlig.render.folder.deck_identity`), creation time, engine and
  library versions;
* ``[inputs]``: the :class:`~drumlig.render.scene.Scene`, every section;
* ``[derived]``: the :class:`~drumlig.render.scene.Derived` numbers (contact parameters, time
  step, step plan, ring, box);
* ``[output]``: dump columns and dump file patterns;
* ``[meshes]``: the faceting of each wall mesh;
* ``[templates]``: the user template folder (``folder``) and, per template the decks use,
  where it came from and the first 16 hex digits of its sha256 (absent in folders rendered
  before deck ids).

:func:`read_tables` is the one reader of the file; :class:`RunRecord` gives its typed view.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import cached_property
from pathlib import Path
from typing import Any

from drumlig.errors import ConfigError, RunFolderError
from drumlig.files import read_toml, write_atomic
from drumlig.layout import DUMP_COLUMNS_FILE, DUMP_DIR, HEAT_LOG, SCENE_FILE, WALL_HEAT_DUMPS
from drumlig.render.fidelity import fidelity_of
from drumlig.render.heat import deck_columns, wall_mesh_ids
from drumlig.render.scene import Derived, Scene, environment_versions

__all__ = ["RunRecord", "read_tables", "scene_record", "TABLES", "write_dump_columns"]

#: The tables of ``scene.toml``; the first four are required.
TABLES = ("run", "inputs", "derived", "output", "meshes", "templates")
_REQUIRED = TABLES[:4]


def read_tables(run_dir: str | Path) -> dict[str, dict[str, Any]]:
    """The tables of ``run_dir/scene.toml`` as plain dicts (``meshes`` may be empty).

    Raises
    ------
    RunFolderError
        No ``scene.toml``, not valid TOML, or a required table missing.
    """
    path = Path(run_dir)
    file = path / SCENE_FILE
    if not file.is_file():
        raise RunFolderError(f"{str(path)!r} is not a run folder (no {SCENE_FILE})")
    try:
        data = read_toml(file, "scene record")
    except ConfigError as exc:
        raise RunFolderError(str(exc)) from None
    missing = [t for t in _REQUIRED if t not in data]
    if missing:
        raise RunFolderError(f"{str(file)!r} has no [{missing[0]}] table")
    bad = [t for t in TABLES if t in data and not isinstance(data[t], dict)]
    if bad:
        raise RunFolderError(f"{str(file)!r}: [{bad[0]}] must be a table, got {data[bad[0]]!r}")
    return {t: dict(data.get(t) or {}) for t in TABLES}


@dataclass(frozen=True)
class RunRecord:
    """A run folder's ``scene.toml``, read back.

    ``tables`` holds the file as read; :attr:`scene` and :attr:`derived` are its typed view.
    """

    path: Path
    tables: dict[str, dict[str, Any]] = field(repr=False)

    @classmethod
    def load(cls, run_dir: str | Path) -> "RunRecord":
        return cls(Path(run_dir), read_tables(run_dir))

    @property
    def run(self) -> dict[str, Any]:
        """``[run]``: name, id, created, liggghts and library versions."""
        return self.tables["run"]

    @property
    def inputs(self) -> dict[str, Any]:
        """``[inputs]`` as written (use :attr:`scene` for the typed inputs)."""
        return self.tables["inputs"]

    @property
    def output(self) -> dict[str, Any]:
        return self.tables["output"]

    @property
    def meshes(self) -> dict[str, Any]:
        return self.tables["meshes"]

    @property
    def id(self) -> str:
        """The scene id: the inputs alone (:attr:`Scene.id`)."""
        return self.run["id"]

    @property
    def deck_id(self) -> str | None:
        """The deck id: inputs, drumlig version and templates (None: rendered before deck ids)."""
        return self.run.get("deck_id")

    @property
    def fidelity(self) -> str:
        """The fidelity preset the inputs carry (:func:`~drumlig.render.fidelity.fidelity_of`):
        recorded at render, computed from the inputs for runs rendered before it was."""
        return self.run.get("fidelity") or fidelity_of(self.scene)

    @property
    def templates(self) -> dict[str, Any]:
        """``[templates]``: the user folder and each template's origin and sha256."""
        return self.tables["templates"]

    @cached_property
    def scene(self) -> Scene:
        return Scene.from_record(self.inputs)

    @cached_property
    def derived(self) -> Derived:
        """The derived numbers, typed."""
        try:
            return Derived.from_dict(self.tables["derived"])
        except (ConfigError, TypeError) as exc:
            raise RunFolderError(f"{str(self.path / SCENE_FILE)!r}: {exc}") from None


def scene_record(scene: Scene, derived: Derived, faceting: dict[str, Any], created: str,
                 engine: str, deck: Any = None) -> dict[str, Any]:
    """The content of ``scene.toml`` (tables of plain values).

    ``deck`` is the :class:`~drumlig.render.folder.DeckIdentity` of the decks written beside
    it (its id goes into ``[run] deck_id``, its templates into ``[templates]``)."""
    run = {"name": scene.name, "id": scene.id, "fidelity": fidelity_of(scene)}
    if deck is not None:
        run["deck_id"] = deck.id
    record = {
        "run": {**run, "created": created, "liggghts": engine, **environment_versions()},
        "inputs": scene.to_dict(),
        "derived": derived.to_dict(),
        "output": {
            "dump_columns": list(deck_columns(scene)),  # with heat, its columns follow the scene's
            "ring_dumps": f"{DUMP_DIR}/ring_*.{scene.output.dump_extension}",
            "full_dumps": f"{DUMP_DIR}/full_*.{scene.output.dump_extension}",
            "settled_dumps": f"{DUMP_DIR}/settled_*.{scene.output.dump_extension}",
        },
        "meshes": faceting,
    }
    if scene.heat is not None:
        record["output"]["heat_log"] = f"{DUMP_DIR}/{HEAT_LOG}"
        record["output"]["wall_heat_dumps"] = f"{DUMP_DIR}/{WALL_HEAT_DUMPS}"
        # the mesh order of fix walls: the first column of the wall heat dumps indexes it
        record["output"]["wall_meshes"] = list(wall_mesh_ids(scene))
    if deck is not None:
        record["templates"] = deck.table()
    return record


def write_dump_columns(run_dir: str | Path) -> Path:
    """Write ``<run>/dumps/columns.txt``: a comment line, then one dump column name a line.

    The names are ``[output] dump_columns``, in the order of the deck's ``dump custom`` line:
    the order of the values of every atom in a binary frame, which carries no names (LPP,
    pizza and other readers need them).  Returns the path written.

    Raises
    ------
    RunFolderError
        No readable record, or its ``dump_columns`` is not a list of names.
    """
    record = RunRecord.load(run_dir)
    cols = record.output.get("dump_columns")
    if not isinstance(cols, (list, tuple)) or not cols or not all(isinstance(c, str) and c for c in cols):
        raise RunFolderError(f"{str(record.path)!r}: scene.toml [output] dump_columns must be a list of names, got {cols!r}")
    path = Path(run_dir) / DUMP_DIR / DUMP_COLUMNS_FILE
    path.parent.mkdir(parents=True, exist_ok=True)
    head = (f"# drumlig dump columns of run {record.path.name} (scene id {record.id}), one a line, in the order "
            f"of the values of each atom in every dumps/ frame (binary frames carry no names)")
    write_atomic(path, head + "\n" + "\n".join(cols) + "\n")
    return path
