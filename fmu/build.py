"""Build memcosim's FMI 2.0 co-simulation FMUs from their C sources.

Each model lives in a folder beside this file (``fmu/multirotor/``: ``modelDescription.xml``,
``config.h``, the model's C source, ``readme.md``, ``reference.csv``); the FMI glue shared by
every model is in ``fmu/common/``. The FMI 2.0 headers come from fmpy's package folder
(``fmpy/c-code/``), so fmpy is needed to build as well as to run.

:func:`fmu_path` is the entry point for code that needs an FMU: it returns a cached ``.fmu``,
compiling it with the system C compiler on first use. The cache file name carries a hash of
everything that goes into the binary (sources, model description, FMI headers, compiler
identity and flags), so a changed source is rebuilt and an unchanged one never is. The cache
is ``~/.cache/memcosim/fmu/`` (a per-user temporary folder if that is not writable).

From the command line, ``python -m fmu.build --out PATH`` writes the FMU to ``PATH`` (a file
name, or an existing folder to write ``<model>.fmu`` into) and prints its path.

An FMU is a zip archive holding ``modelDescription.xml``, ``binaries/<platform>/<id>.<ext>``
(exporting every ``fmi2*`` function and nothing else), ``sources/`` (so other tools can
rebuild it, e.g. ``fmpy.build.build_platform_binary``) and ``documentation/readme.md``.
"""

from __future__ import annotations

import ctypes
import hashlib
import os
import re
import shutil
import subprocess
import sys
import tempfile
import zipfile
from collections.abc import Sequence
from pathlib import Path

FMU_ROOT = Path(__file__).resolve().parent
COMMON_DIR = FMU_ROOT / "common"
MODELS = ("multirotor",)
DEFAULT_MODEL = "multirotor"

#: Every function of the FMI 2.0 C API; a built binary must export all of them.
FMI2_FUNCTIONS = (
    "fmi2GetTypesPlatform", "fmi2GetVersion", "fmi2SetDebugLogging",
    "fmi2Instantiate", "fmi2FreeInstance",
    "fmi2SetupExperiment", "fmi2EnterInitializationMode", "fmi2ExitInitializationMode",
    "fmi2Terminate", "fmi2Reset",
    "fmi2GetReal", "fmi2GetInteger", "fmi2GetBoolean", "fmi2GetString",
    "fmi2SetReal", "fmi2SetInteger", "fmi2SetBoolean", "fmi2SetString",
    "fmi2GetFMUstate", "fmi2SetFMUstate", "fmi2FreeFMUstate",
    "fmi2SerializedFMUstateSize", "fmi2SerializeFMUstate", "fmi2DeSerializeFMUstate",
    "fmi2GetDirectionalDerivative",
    "fmi2EnterEventMode", "fmi2NewDiscreteStates", "fmi2EnterContinuousTimeMode",
    "fmi2CompletedIntegratorStep", "fmi2SetTime", "fmi2SetContinuousStates",
    "fmi2GetDerivatives", "fmi2GetEventIndicators", "fmi2GetContinuousStates",
    "fmi2GetNominalsOfContinuousStates",
    "fmi2SetRealInputDerivatives", "fmi2GetRealOutputDerivatives",
    "fmi2DoStep", "fmi2CancelStep",
    "fmi2GetStatus", "fmi2GetRealStatus", "fmi2GetIntegerStatus", "fmi2GetBooleanStatus",
    "fmi2GetStringStatus",
)  # fmt: skip

C_FLAGS = ("-std=c99", "-O2", "-fPIC", "-shared", "-fvisibility=hidden")
WARNING_FLAGS = ("-Wall", "-Wextra", "-pedantic")
COMPILERS = ("cc", "gcc", "clang")
_FIXED_ZIP_TIME = (1980, 1, 1, 0, 0, 0)


class FMUBuildError(RuntimeError):
    """An FMU could not be built (no compiler, a compiler error, an inconsistent model)."""


def model_dir(model: str) -> Path:
    """The source folder of ``model``."""
    if model not in MODELS:
        raise ValueError(f"unknown model {model!r}; available: {', '.join(MODELS)}")
    return FMU_ROOT / model


def fmi_headers_dir() -> Path:
    """The folder holding ``fmi2Functions.h`` and friends (shipped by fmpy)."""
    try:
        import fmpy
    except ImportError:
        raise FMUBuildError(
            "building an FMU needs fmpy (for the FMI 2.0 headers): pip install fmpy"
        ) from None
    headers = Path(fmpy.__file__).resolve().parent / "c-code"
    if not (headers / "fmi2Functions.h").is_file():
        raise FMUBuildError(f"fmpy's FMI 2.0 headers are missing from {headers}")
    return headers


def platform_binary() -> tuple[str, str]:
    """``(platform folder, shared library extension)`` of this machine, as FMI 2.0 names them."""
    if sys.platform.startswith("linux"):
        system, ext = "linux", ".so"
    elif sys.platform == "darwin":
        system, ext = "darwin", ".dylib"
    else:
        raise FMUBuildError(f"building FMUs on {sys.platform} is not supported (Linux, macOS)")
    bits = "64" if sys.maxsize > 2**32 else "32"
    return system + bits, ext


def find_compiler(compiler: str | None = None) -> str:
    """Absolute path of the C compiler: ``compiler`` if given, else the first of cc/gcc/clang."""
    candidates = (compiler,) if compiler else COMPILERS
    for name in candidates:
        found = shutil.which(name)
        if found:
            return found
    if compiler:
        raise FMUBuildError(f"C compiler {compiler!r} not found")
    raise FMUBuildError(
        "no C compiler found (tried cc, gcc, clang): install one "
        "(Debian/Ubuntu: apt-get install gcc) to build the vehicle FMU"
    )


def _compiler_identity(compiler: str) -> str:
    try:
        proc = subprocess.run(
            [compiler, "--version"], capture_output=True, text=True, timeout=30, check=False
        )
    except (OSError, subprocess.SubprocessError) as exc:
        raise FMUBuildError(f"cannot run the C compiler {compiler!r}: {exc}") from None
    return proc.stdout.strip()


def source_files(model: str) -> list[Path]:
    """The C sources and headers of ``model`` (shared glue first), as shipped in ``sources/``."""
    files = sorted(COMMON_DIR.glob("*.[ch]")) + sorted(model_dir(model).glob("*.[ch]"))
    names = [f.name for f in files]
    if len(set(names)) != len(names):
        raise FMUBuildError(f"source file names of {model!r} clash with fmu/common/: {names}")
    return files


def read_guid(model: str) -> str:
    """The guid of ``model``'s modelDescription.xml, checked against its config.h."""
    xml = (model_dir(model) / "modelDescription.xml").read_text(encoding="utf-8")
    found = re.search(r'\bguid="([^"]+)"', xml)
    config = (model_dir(model) / "config.h").read_text(encoding="utf-8")
    in_config = re.search(r'#define\s+MODEL_GUID\s+"([^"]+)"', config)
    if not found or not in_config:
        raise FMUBuildError(f"{model}: guid missing from modelDescription.xml or config.h")
    if found.group(1) != in_config.group(1):
        raise FMUBuildError(
            f"{model}: modelDescription.xml guid {found.group(1)} differs from config.h "
            f"MODEL_GUID {in_config.group(1)}"
        )
    return found.group(1)


def default_cache_dir() -> Path:
    """``~/.cache/memcosim/fmu``, or a per-user temporary folder if that is not writable."""
    preferred = Path.home() / ".cache" / "memcosim" / "fmu"
    try:
        preferred.mkdir(parents=True, exist_ok=True)
        if os.access(preferred, os.W_OK | os.X_OK):
            return preferred
    except OSError:
        pass
    fallback = Path(tempfile.gettempdir()) / f"memcosim-fmu-{os.getuid()}"
    fallback.mkdir(mode=0o700, parents=True, exist_ok=True)
    return fallback


def build_key(model: str, compiler: str) -> str:
    """A hash of everything that goes into ``model``'s FMU built with ``compiler``."""
    h = hashlib.sha256()
    h.update(f"memcosim-fmu-1\0{model}\0{platform_binary()}\0".encode())
    h.update(_compiler_identity(compiler).encode() + b"\0")
    h.update(" ".join(C_FLAGS + WARNING_FLAGS).encode() + b"\0")
    inputs = [*source_files(model), model_dir(model) / "modelDescription.xml"]
    inputs += [model_dir(model) / "readme.md"]
    inputs += sorted(fmi_headers_dir().glob("fmi2*.h"))
    for path in inputs:
        h.update(path.name.encode() + b"\0")
        h.update(path.read_bytes() if path.exists() else b"")
        h.update(b"\0")
    return h.hexdigest()[:16]


def _check_exports(library: Path) -> None:
    try:
        lib = ctypes.CDLL(str(library))
    except OSError as exc:
        raise FMUBuildError(f"the built library cannot be loaded: {exc}") from None
    missing = [name for name in FMI2_FUNCTIONS if not hasattr(lib, name)]
    if missing:
        raise FMUBuildError(f"the built library does not export {', '.join(missing)}")


def compile_library(model: str, out_dir: Path, compiler: str, werror: bool = False) -> Path:
    """Compile ``model``'s shared library into ``out_dir``; returns its path.

    Raises :class:`FMUBuildError` with the compiler's messages if it fails, or, with
    ``werror``, if it prints any warning.
    """
    platform, ext = platform_binary()
    headers = fmi_headers_dir()
    library = out_dir / f"{model}{ext}"
    sources = [str(f) for f in source_files(model) if f.suffix == ".c"]
    command = [
        compiler,
        *C_FLAGS,
        *WARNING_FLAGS,
        f"-I{COMMON_DIR}",
        f"-I{model_dir(model)}",
        f"-I{headers}",
        *sources,
        "-o",
        str(library),
        "-lm",
    ]
    if platform.startswith("linux"):
        command.insert(-1, "-Wl,-z,defs")
    try:
        proc = subprocess.run(command, capture_output=True, text=True, timeout=300, check=False)
    except (OSError, subprocess.SubprocessError) as exc:
        raise FMUBuildError(f"cannot run the C compiler {compiler!r}: {exc}") from None
    messages = (proc.stdout + proc.stderr).strip()
    if proc.returncode != 0:
        raise FMUBuildError(f"compiling the {model} FMU failed:\n{messages}")
    if werror and messages:
        raise FMUBuildError(f"compiling the {model} FMU printed warnings:\n{messages}")
    _check_exports(library)
    return library


def _zip_write(archive: zipfile.ZipFile, name: str, data: bytes, executable: bool = False) -> None:
    info = zipfile.ZipInfo(name, date_time=_FIXED_ZIP_TIME)
    info.compress_type = zipfile.ZIP_DEFLATED
    info.external_attr = (0o755 if executable else 0o644) << 16
    archive.writestr(info, data)


def _package(model: str, library: Path, destination: Path) -> None:
    platform, ext = platform_binary()
    folder = model_dir(model)
    fd, tmp_name = tempfile.mkstemp(prefix=f".{destination.name}.", dir=destination.parent)
    os.close(fd)
    tmp = Path(tmp_name)
    try:
        with zipfile.ZipFile(tmp, "w") as archive:
            _zip_write(
                archive, "modelDescription.xml", (folder / "modelDescription.xml").read_bytes()
            )
            _zip_write(
                archive, f"binaries/{platform}/{model}{ext}", library.read_bytes(), executable=True
            )
            for source in source_files(model):
                _zip_write(archive, f"sources/{source.name}", source.read_bytes())
            readme = folder / "readme.md"
            if readme.exists():
                _zip_write(archive, "documentation/readme.md", readme.read_bytes())
        os.chmod(tmp, 0o644)
        os.replace(tmp, destination)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise


def build_fmu(
    model: str = DEFAULT_MODEL,
    out: str | os.PathLike[str] | None = None,
    *,
    cache_dir: str | os.PathLike[str] | None = None,
    compiler: str | None = None,
    force: bool = False,
    werror: bool = False,
) -> Path:
    """Build ``model``'s FMU and return its path.

    With ``out`` the FMU is written there (a file, or ``<model>.fmu`` inside an existing
    folder); otherwise it is the cached copy. The cache is reused unless ``force``.
    Raises :class:`FMUBuildError` on failure.
    """
    read_guid(model)
    cc = find_compiler(compiler)
    cache = Path(cache_dir) if cache_dir is not None else default_cache_dir()
    cache.mkdir(parents=True, exist_ok=True)
    cached = cache / f"{model}-{build_key(model, cc)}.fmu"
    if force or not cached.is_file():
        with tempfile.TemporaryDirectory(prefix="memcosim-fmu-build-") as work:
            library = compile_library(model, Path(work), cc, werror=werror)
            _package(model, library, cached)
    if out is None:
        return cached
    destination = Path(out)
    if destination.is_dir():
        destination = destination / f"{model}.fmu"
    destination.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp_name = tempfile.mkstemp(prefix=f".{destination.name}.", dir=destination.parent)
    os.close(fd)
    try:
        shutil.copyfile(cached, tmp_name)
        os.chmod(tmp_name, 0o644)
        os.replace(tmp_name, destination)
    except BaseException:
        Path(tmp_name).unlink(missing_ok=True)
        raise
    return destination


_resolved: dict[str, Path] = {}


def fmu_path(model: str = DEFAULT_MODEL) -> Path:
    """The cached FMU of ``model``, built on first use (once per process)."""
    path = _resolved.get(model)
    if path is None or not path.is_file():
        path = build_fmu(model)
        _resolved[model] = path
    return path


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m fmu.build --out PATH``: write an FMU and print its path."""
    from memcosim.cli import OneLineParser

    parser = OneLineParser(
        prog="python -m fmu.build", description="Build a memcosim FMI 2.0 co-simulation FMU."
    )
    parser.add_argument("--out", required=True, help="the .fmu file to write, or a folder")
    parser.add_argument("--model", default=DEFAULT_MODEL, choices=MODELS, help="which model")
    parser.add_argument("--cc", default=None, help="the C compiler (default: cc, gcc or clang)")
    parser.add_argument("--force", action="store_true", help="rebuild even if cached")
    parser.add_argument("--werror", action="store_true", help="fail on compiler warnings")
    args = parser.parse_args(argv)
    try:
        path = build_fmu(
            args.model, args.out, compiler=args.cc, force=args.force, werror=args.werror
        )
    except FMUBuildError as exc:
        first, *_ = str(exc).splitlines() or ["build failed"]
        sys.stderr.write(f"error: {first}\n")
        detail = "\n".join(str(exc).splitlines()[1:])
        if detail:
            sys.stderr.write(detail + "\n")
        return 1
    except OSError as exc:
        sys.stderr.write(f"error: cannot write {args.out!r}: {exc.strerror}\n")
        return 1
    print(path)
    return 0


if __name__ == "__main__":
    from memcosim.cli import run_cli

    sys.exit(run_cli(main))
