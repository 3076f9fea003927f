"""Content-named assets of a dataset folder (meshes/, environments/, textures/) and the paths
samples name them by: written while a scene is sampled, read by every renderer. Storage failures
(disk full, read-only) while writing them are `generator.storage.StorageError`, not sample failures.
"""

from __future__ import annotations

import contextlib
import hashlib
from pathlib import Path

import numpy as np
import trimesh

from generator.scene.objects.meshes import save_ply
from generator.scene.set.environments import copy_user_hdri, materialize_procedural, procedural_name, user_copy_name
from generator.scene.set.surfaces import copy_texture, file_digest
from generator.storage import DISK_ERRNOS, StorageError


class DatasetStore:
    """Content-named assets of one dataset folder (implements sampling.AssetStore)."""

    def __init__(self, root: Path):
        self.root = Path(root)

    def mesh(self, mesh: trimesh.Trimesh, face_part: np.ndarray) -> str:
        with _disk_errors_named(self.root / "meshes", "could not write a mesh"):
            return "meshes/" + save_ply(mesh, face_part, self.root / "meshes")

    def environment(self, params: dict) -> str:
        target = self.root / "environments" / procedural_name(params)
        with _disk_errors_named(target, "could not write the procedural environment"):
            materialize_procedural(params, self.root / "environments")
        return "environments/" + procedural_name(params)

    def environment_file(self, path: Path) -> str:
        """A user HDRI, copied into the dataset once (content-named), so the dataset renders anywhere."""
        folder = self.root / "environments"
        try:
            return "environments/" + copy_user_hdri(path, folder).name
        except OSError as err:
            if err.errno not in DISK_ERRNOS:
                raise
            raise StorageError(
                folder / user_copy_name(path), f"could not copy the HDRI {Path(path).name}", err
            ) from err

    def texture_file(self, path: Path) -> str:
        """A user texture map (PBR set), copied into the dataset once (content-named)."""
        folder = self.root / "textures"
        with _disk_errors_named(folder / Path(path).name, f"could not copy the texture {Path(path).name}"):
            return "textures/" + copy_texture(path, folder)


@contextlib.contextmanager
def _disk_errors_named(path: Path, what: str):
    """A full / read-only disk while writing an asset: StorageError naming `path` (its OSError may not)."""
    try:
        yield
    except StorageError:
        raise
    except OSError as err:
        if err.errno not in DISK_ERRNOS:
            raise
        raise StorageError(path, what, err) from err


class NamingStore(DatasetStore):
    """Names assets without writing them (dry runs, `opacify validate`, tests)."""

    def __init__(self):
        super().__init__(Path("."))

    def mesh(self, mesh, face_part) -> str:
        return "meshes/" + hashlib.sha256(np.asarray(mesh.vertices).tobytes()).hexdigest()[:16] + ".ply"

    def environment(self, params) -> str:
        return "environments/" + procedural_name(params)

    def environment_file(self, path) -> str:
        return "environments/" + user_copy_name(path)

    def texture_file(self, path) -> str:
        return "textures/" + file_digest(Path(path)) + Path(path).suffix.lower()


def store_texture(store, png: bytes) -> str:
    """Content-named `textures/<hash>.png` under the dataset (written unless the store only names)."""
    name = "textures/" + hashlib.sha256(png).hexdigest()[:16] + ".png"
    root = getattr(store, "root", None)
    if root is not None and not isinstance(store, NamingStore):
        path = Path(root) / name
        if not path.exists():
            path.parent.mkdir(parents=True, exist_ok=True)
            tmp = path.with_name(path.name + ".tmp")
            tmp.write_bytes(png)
            tmp.replace(path)
    return name
