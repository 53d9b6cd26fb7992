"""Reading `.npz` files without unpickling arbitrary objects.

The DLow-format H36M file stores a dict inside a 0-d object array, which `np.load` can only read
with `allow_pickle=True`, and that would run any code a crafted file carries. Here the pickle
stream is read by an unpickler that only knows how to rebuild numpy arrays and dtypes.
"""

import codecs
import io
import pickle
import zipfile
from pathlib import Path

import numpy as np

from swiftdiff.errors import DataError

_reconstruct = np.zeros(0).__reduce__()[0]
_scalar = np.float64(0).__reduce__()[0]
_ALLOWED_GLOBALS = {
    ("numpy.core.multiarray", "_reconstruct"): _reconstruct,
    ("numpy._core.multiarray", "_reconstruct"): _reconstruct,
    ("numpy.core.multiarray", "scalar"): _scalar,
    ("numpy._core.multiarray", "scalar"): _scalar,
    ("numpy", "ndarray"): np.ndarray,
    ("numpy", "dtype"): np.dtype,
    ("_codecs", "encode"): codecs.encode,
}


class _ArrayOnlyUnpickler(pickle.Unpickler):
    def find_class(self, module: str, name: str):
        try:
            return _ALLOWED_GLOBALS[(module, name)]
        except KeyError:
            raise pickle.UnpicklingError(f"refusing to load '{module}.{name}'") from None


def _read_member(path: Path, archive: zipfile.ZipFile, key: str) -> object:
    with archive.open(f"{key}.npy") as member:
        stream = io.BytesIO(member.read())
    version = np.lib.format.read_magic(stream)
    read_header = np.lib.format.read_array_header_1_0 if version == (1, 0) else np.lib.format.read_array_header_2_0
    shape, _, dtype = read_header(stream)
    if not dtype.hasobject:
        stream.seek(0)
        return np.lib.format.read_array(stream, allow_pickle=False)
    try:
        array = _ArrayOnlyUnpickler(stream).load()
    except (pickle.UnpicklingError, EOFError, AttributeError, TypeError, ValueError) as error:
        raise DataError(f"{path}: key '{key}' cannot be read safely ({error})") from None
    if not isinstance(array, np.ndarray) or array.shape != shape:
        raise DataError(f"{path}: key '{key}' is not a well-formed array")
    return array.item() if array.shape == () else array


def read_npz(path: Path, key: str) -> object:
    """The value stored under `key` in the `.npz` file at `path`: an array, or the object a 0-d
    object array holds (the DLow dict). Every failure is a `DataError` naming the file."""
    if path.is_dir():
        raise DataError(f"data file {path}: a folder, not a file")
    if not path.is_file():
        raise DataError(f"data file not found: {path}")
    try:
        with zipfile.ZipFile(path) as archive:
            keys = [name.removesuffix(".npy") for name in archive.namelist()]
            if key not in keys:
                found = ", ".join(keys) or "nothing"
                raise DataError(f"{path}: no key '{key}' (the file holds: {found})")
            return _read_member(path, archive, key)
    except DataError:
        raise
    except Exception as error:  # damaged bytes reach zipfile, zlib and numpy's header parser as any error
        reason = str(error).splitlines()[0] if str(error) else type(error).__name__
        raise DataError(f"{path}: not a readable .npz file ({reason})") from None
