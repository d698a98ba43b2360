"""How jaxftc sets up JAX: double precision, one host device per usable core, and the
persistent compilation cache.

:func:`configure` runs when ``jaxftc`` is imported and does not import JAX itself (``import
jax`` takes 1-2 s, and ``jaxftc list`` must not pay it). Before JAX starts it sets JAX's own
environment variables, which JAX reads once when it is imported; if JAX is already imported it
updates ``jax.config`` instead, as far as that is still possible.

- **Double precision** (``jax_enable_x64``), always: the exo-state ``z`` of the sensor
  observer grows as the integral of the outputs.
- **Host devices** (``jax_num_cpu_devices``): on CPU, XLA runs one program on one core; with
  one host device per core, the batched entry points (``run_batch``, the studies, sweeps,
  tuning batches) shard their realisations over every core. The number is
  ``JAXFTC_CPU_DEVICES`` if set (an integer, or ``auto``), else ``JAX_NUM_CPU_DEVICES`` if set,
  else the cores this process may run on (``os.sched_getaffinity``). It only applies to the
  CPU backend: on a GPU the accelerator devices are used as they are. It cannot change once
  JAX has created its CPU backend (the first computation).
- **Persistent compilation cache** (``jax_compilation_cache_dir``): a compiled program is
  written to disk and a later process of the same program skips compilation. The directory is
  ``JAXFTC_COMPILE_CACHE`` if set (``0``/``off``/``none`` disables it), else
  ``JAX_COMPILATION_CACHE_DIR`` if set, else ``$XDG_CACHE_HOME/jaxftc/xla`` (by default
  ``~/.cache/jaxftc/xla``). Every program is cached, also those that compile in under JAX's
  default of 1 s (``JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS`` overrides it).
  :func:`cache_stats` counts the hits and misses of this process. XLA's own caches in that
  folder (``JAX_PERSISTENT_CACHE_ENABLE_XLA_CACHES``, on a GPU the per-fusion autotune cache)
  are off unless that variable asks for them: they put the folder's path into every key, so
  a moved cache would never hit. jaxftc seals the entries it writes there with the SHA-256
  of their key and content and checks them on read (:func:`verify_compile_cache`): a
  truncated, swapped or altered entry is a miss and is replaced, with one warning. The LMI solutions of the
  designs are kept in its subfolder ``jaxftc-design`` (:mod:`jaxftc.design.stored`), and are
  off when it is.

- **Vector width** (XLA:CPU's ``--xla_cpu_prefer_vector_width``): XLA keeps 256-bit vectors
  by default; where the CPU has AVX-512 (``avx512f`` in ``/proc/cpuinfo``) jaxftc asks for
  512 (the batched step ran 1.13x faster, ``docs/performance.md``). ``JAXFTC_VECTOR_WIDTH``
  (``256``, ``512`` or ``auto``) overrides it; a ``--xla_cpu_prefer_vector_width`` the user
  put in ``XLA_FLAGS`` is kept as it is. It is added to ``XLA_FLAGS`` before JAX starts its
  CPU backend (XLA reads the flags once) and reported in ``--json``'s ``runtime``.

The command line has ``--cpu-devices N`` and ``--no-compile-cache`` for the same settings.
"""

from __future__ import annotations

import os
import re
import sys
from pathlib import Path

#: settings of the last :func:`configure` call: {"cpu_devices": int, "compile_cache": str|None,
#: "vector_width": int|None, "vector_width_source": str}
SETTINGS: dict = {}
_OFF = ("0", "off", "none", "false", "no", "")
#: cache every program, the small ones too (JAX's default caches only programs that compile in
#: over 1 s): a study's hundred small programs (realisation inputs, reductions) compile in
#: 3-5 s together; cached, a repeated ``thresholds`` took 5.9 s instead of 11.0 s end to end
MIN_COMPILE_TIME_S = 0.0
_STATS = {"hits": 0, "misses": 0, "requests": 0}
#: seconds this process spent tracing, lowering and compiling with XLA, summed over every
#: program (the small ones too, and those compiled in a background thread meanwhile)
_TIMES = {"trace_s": 0.0, "lower_s": 0.0, "xla_compile_s": 0.0}
#: the block programs this process loaded from, traced for and wrote to the trace store
#: (:mod:`jaxftc.simulate.stored` counts them)
TRACE_STATS: dict = {"loaded": 0, "traced": 0, "stored": 0}
_DURATIONS = {"/jax/core/compile/jaxpr_trace_duration": "trace_s",
              "/jax/core/compile/jaxpr_to_mlir_module_duration": "lower_s",
              "/jax/core/compile/backend_compile_duration": "xla_compile_s"}
_LISTENING = False


def usable_cores() -> int:
    """Cores this process may run on (its CPU affinity), at least 1."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except (AttributeError, OSError):  # not on Linux
        return max(1, os.cpu_count() or 1)


def default_cache_dir() -> Path:
    """``$XDG_CACHE_HOME/jaxftc/xla`` (``~/.cache/jaxftc/xla``)."""
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return Path(base) / "jaxftc" / "xla"


def _cpu_devices(cpu_devices: int | str | None) -> int:
    from jaxftc.errors import EnvironmentSettingError

    source = "--cpu-devices"
    if cpu_devices is None and os.environ.get("JAXFTC_CPU_DEVICES") is not None:
        cpu_devices, source = os.environ["JAXFTC_CPU_DEVICES"], "JAXFTC_CPU_DEVICES"
    if cpu_devices is None and os.environ.get("JAX_NUM_CPU_DEVICES"):
        cpu_devices, source = os.environ["JAX_NUM_CPU_DEVICES"], "JAX_NUM_CPU_DEVICES"
    if cpu_devices is None or str(cpu_devices).strip().lower() == "auto":
        return usable_cores()
    err = ValueError if source == "--cpu-devices" else EnvironmentSettingError
    try:
        n = int(str(cpu_devices).strip())
    except ValueError:
        raise err(f"{source}: the number of CPU devices must be a positive integer or "
                  f"'auto', got {cpu_devices!r} (--cpu-devices / JAXFTC_CPU_DEVICES)") from None
    if not 1 <= n <= 4096:
        raise err(f"{source}: the number of CPU devices must lie in 1 .. 4096 (or 'auto'), "
                  f"got {n} (--cpu-devices / JAXFTC_CPU_DEVICES)")
    return n


def _cache_dir(compile_cache: str | os.PathLike | bool | None) -> str | None:
    from jaxftc.errors import EnvironmentSettingError

    if compile_cache is False:
        return None
    if compile_cache is None or compile_cache is True:
        env = os.environ.get("JAXFTC_COMPILE_CACHE")
        name = "JAXFTC_COMPILE_CACHE"
        if env is not None and env.strip().lower() in _OFF:
            return None
        if env is None and os.environ.get("JAX_COMPILATION_CACHE_DIR"):
            env, name = os.environ["JAX_COMPILATION_CACHE_DIR"], "JAX_COMPILATION_CACHE_DIR"
        if env is None:
            return str(default_cache_dir())
        if os.path.exists(env) and not os.path.isdir(env):
            raise EnvironmentSettingError(
                f"{name}={env!r}: is a file, not a folder; give a folder for the compilation "
                f"cache, or {name}=off")
        if "\0" in env:
            raise EnvironmentSettingError(f"{name}: a path cannot hold a NUL character")
        return env
    text = os.fspath(compile_cache)
    return None if text.strip().lower() in _OFF else text


def check_environment() -> None:
    """Raise :class:`~jaxftc.errors.EnvironmentSettingError` (naming the variable and the
    values it takes) when an environment variable jaxftc reads has a value it cannot use;
    the command line refuses such a value with exit status 2 before anything runs."""
    _cpu_devices(None)
    _cache_dir(None)
    vector_width()


#: the vector widths (bits) ``JAXFTC_VECTOR_WIDTH`` may name, besides ``auto``
VECTOR_WIDTHS = (256, 512)
_VW_FLAG = "--xla_cpu_prefer_vector_width"
_XLA_FLAGS_AS_GIVEN: str | None = None


def cpu_has_avx512(cpuinfo: str = "/proc/cpuinfo") -> bool:
    """True when the CPU's flags (``/proc/cpuinfo``) include ``avx512f``; False elsewhere
    (not Linux, not x86, unreadable)."""
    try:
        with open(cpuinfo) as f:
            for line in f:
                if line.startswith("flags"):
                    return "avx512f" in line.split(":", 1)[-1].split()
    except OSError:
        pass
    return False


def _user_vector_width(xla_flags: str) -> int | None:
    """The width set by a ``--xla_cpu_prefer_vector_width=N`` in ``xla_flags``, else None."""
    m = re.findall(_VW_FLAG + r"=(\d+)", xla_flags)
    return int(m[-1]) if m else None


def vector_width(env: str | None = None, xla_flags: str | None = None,
                 avx512: bool | None = None) -> tuple[int | None, str]:
    """``(bits, source)``: the vector width XLA:CPU is asked for and why. ``source`` is
    ``"XLA_FLAGS"`` (the user's flag, kept), ``"JAXFTC_VECTOR_WIDTH"``, ``"avx512"`` (auto,
    the CPU has it) or ``"default"`` (auto without AVX-512: XLA's own, ``bits`` None).
    Arguments default to the environment and the CPU; a bad ``JAXFTC_VECTOR_WIDTH`` raises
    a ValueError naming it and the values it takes."""
    env = os.environ.get("JAXFTC_VECTOR_WIDTH") if env is None else env
    xla_flags = os.environ.get("XLA_FLAGS", "") if xla_flags is None else xla_flags
    user = _user_vector_width(xla_flags)
    if user is not None:
        return user, "XLA_FLAGS"
    text = (env or "auto").strip().lower()
    if text != "auto":
        try:
            bits = int(text)
        except ValueError:
            bits = None
        if bits not in VECTOR_WIDTHS:
            from jaxftc.errors import EnvironmentSettingError

            raise EnvironmentSettingError(f"JAXFTC_VECTOR_WIDTH must be 256, 512 or auto, got {env!r} (the "
                             f"XLA:CPU vector width in bits; unset it for auto)")
        return bits, "JAXFTC_VECTOR_WIDTH"
    if cpu_has_avx512() if avx512 is None else avx512:
        return 512, "avx512"
    return None, "default"


def _backend_started() -> bool:
    from jax._src import xla_bridge

    return bool(getattr(xla_bridge, "_backends", None))


def configure(cpu_devices: int | str | None = None,
              compile_cache: str | os.PathLike | bool | None = None,
              vector_width_env: str | None = None) -> dict:
    """Set up JAX for jaxftc (see the module docstring); safe to call again before the first
    JAX computation (the command line calls it with its flags).

    Args:
        cpu_devices: host devices on CPU (an int >= 1 or ``"auto"``); ``None``: the
            environment, else every usable core.
        compile_cache: a directory, ``False`` (off) or ``None`` (the environment, else
            ``~/.cache/jaxftc/xla``).
        vector_width_env: ``"256"``, ``"512"`` or ``"auto"`` in place of
            ``JAXFTC_VECTOR_WIDTH`` (``None``: the environment).
    Returns:
        The settings in force: ``{"cpu_devices": int, "compile_cache": str | None,
        "vector_width": int | None, "vector_width_source": str}`` (:func:`vector_width`).
    """
    n = _cpu_devices(cpu_devices)
    cache = _cache_dir(compile_cache)
    global _XLA_FLAGS_AS_GIVEN
    if _XLA_FLAGS_AS_GIVEN is None:  # XLA_FLAGS as the user set it, before jaxftc's flag
        _XLA_FLAGS_AS_GIVEN = os.environ.get("XLA_FLAGS", "")
    width, width_source = vector_width(env=vector_width_env, xla_flags=_XLA_FLAGS_AS_GIVEN)
    flags = os.environ.get("XLA_FLAGS", "")
    if width_source != "XLA_FLAGS" and _user_vector_width(flags) != width:
        if "jax" in sys.modules and _backend_started():  # too late: XLA has read its flags
            width, width_source = _user_vector_width(flags), "default"
        else:
            flags = re.sub(_VW_FLAG + r"=\d+", "", flags)
            flags = flags if width is None else f"{flags} {_VW_FLAG}={width}"
            os.environ["XLA_FLAGS"] = " ".join(flags.split())
    if "jax" not in sys.modules:
        os.environ["JAX_ENABLE_X64"] = "1"
        os.environ["JAX_NUM_CPU_DEVICES"] = str(n)
        if cache is None:
            os.environ.pop("JAX_COMPILATION_CACHE_DIR", None)
        else:
            os.environ["JAX_COMPILATION_CACHE_DIR"] = cache
            os.environ.setdefault("JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS",
                                  str(MIN_COMPILE_TIME_S))
            # XLA's own caches under the folder put its path into every cache key (a moved
            # cache would never hit): off unless asked for
            os.environ.setdefault("JAX_PERSISTENT_CACHE_ENABLE_XLA_CACHES", "none")
    else:
        import jax

        jax.config.update("jax_enable_x64", True)
        if not _backend_started():
            jax.config.update("jax_num_cpu_devices", n)
        elif cpu_devices is not None and jax.device_count("cpu") != n:
            import warnings

            warnings.warn(f"JAX has already started with {jax.device_count('cpu')} CPU "
                          f"device(s); the requested {n} apply only in a new process",
                          stacklevel=2)
        if compile_cache is not None or not jax.config.jax_compilation_cache_dir:
            jax.config.update("jax_compilation_cache_dir", cache)
            if cache is not None and "JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS" not in \
                    os.environ:
                jax.config.update("jax_persistent_cache_min_compile_time_secs",
                                  MIN_COMPILE_TIME_S)
            if cache is not None and "JAX_PERSISTENT_CACHE_ENABLE_XLA_CACHES" not in os.environ:
                jax.config.update("jax_persistent_cache_enable_xla_caches", "none")
    SETTINGS.update(cpu_devices=n, compile_cache=cache, vector_width=width,
                    vector_width_source=width_source)
    return dict(SETTINGS)


def cache_folder(name: str) -> Path | None:
    """``<compile cache>/<name>``, where jaxftc keeps what it stores beside JAX's compiled
    programs (LMI solutions, traced programs), or None when the compilation cache is off."""
    cache = SETTINGS.get("compile_cache")
    return None if cache is None else Path(cache) / name


def dist_version(dist: str) -> str:
    """The installed version of distribution ``dist`` ("none" when it is not installed)."""
    import importlib.metadata

    try:
        return importlib.metadata.version(dist)
    except importlib.metadata.PackageNotFoundError:
        return "none"


def write_via_temp(target: Path, write) -> None:
    """``write(tmp)`` to a unique temporary file beside ``target`` (``tempfile.mkstemp`` in
    its folder), then rename it over ``target``, so a reader never sees a partial file; the
    temporary is removed on failure (the one home of this rule: NetCDF results, the compile
    cache's and the design store's entries)."""
    import tempfile

    fd, tmp = tempfile.mkstemp(prefix=f".{target.name}.", suffix=".tmp", dir=target.parent)
    os.close(fd)
    try:
        write(tmp)
        os.replace(tmp, target)
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)


def write_atomic(path: Path, data: bytes) -> bool:
    """Write ``data`` to ``path`` (:func:`write_via_temp`; its folder made if missing); False
    (nothing left behind) when it cannot be written."""

    def write(tmp: str) -> None:
        with open(tmp, "wb") as f:
            f.write(data)

    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        write_via_temp(path, write)
        return True
    except OSError:
        return False


#: the seal after an entry of JAX's compilation cache written by jaxftc: this tag and the
#: SHA-256 of the entry's key and content (:func:`verify_compile_cache`)
SEAL_TAG = b"jaxftc-sealed-1:"
#: the file suffix of a sealed entry in JAX's compilation cache folder (JAX's own: ``-cache``)
SEALED_SUFFIX = "-jaxftc-cache"
_VERIFYING = False
#: entries of the caches found damaged or foreign this process (each warned about once)
DAMAGED: dict = {"xla": 0, "trace": 0, "design": 0}
_WARNED: set = set()


def digest(key: str, data: bytes) -> bytes:
    """SHA-256 (32 bytes) of ``key`` (UTF-8), a NUL byte and ``data``: the one checksum rule
    of every on-disk store (:func:`seal` appends it to binary blobs, the design store
    :mod:`jaxftc.design.stored` records its hex in a JSON field)."""
    import hashlib

    return hashlib.sha256(key.encode() + b"\0" + data).digest()


def seal(key: str, data: bytes) -> bytes:
    """``data`` with its seal appended: :data:`SEAL_TAG` and :func:`digest` of ``key`` and
    ``data`` (what :func:`unseal` checks)."""
    return data + SEAL_TAG + digest(key, data)


def unseal(key: str, blob: bytes) -> bytes | None:
    """The content of a sealed ``blob`` when its seal matches ``key`` and the content, else
    None (truncated, altered, written under another key, or not sealed)."""
    n = len(SEAL_TAG) + 32
    if len(blob) < n or blob[-n:-32] != SEAL_TAG:
        return None
    data = blob[:-n]
    return data if digest(key, data) == blob[-32:] else None


def damaged(store: str, path) -> None:
    """Count a damaged or foreign cache entry of ``store`` (read as a miss and replaced) and
    warn once per store and process."""
    import warnings

    DAMAGED[store] = DAMAGED.get(store, 0) + 1
    if store not in _WARNED:
        _WARNED.add(store)
        warnings.warn(f"compile cache: a damaged or foreign entry was ignored and is replaced "
                      f"({path}; further ones this run are not reported)", stacklevel=3)


def verify_compile_cache() -> None:
    """Seal the entries jaxftc writes to JAX's persistent compilation cache and check them on
    read (idempotent; JAX imported): an entry whose seal does not match its key and content
    (truncated by a killed process, swapped with another key's, or altered) is a
    miss, removed so that the fresh compile replaces it, and warned about once. JAX's own
    entry writer (``LRUCache.put``) neither replaces an existing file nor writes atomically;
    this one does both. Sealed entries end in :data:`SEALED_SUFFIX`, so JAX's own entries in
    a shared folder are left alone; with a size limit (``jax_compilation_cache_max_size``,
    JAX's eviction) JAX's entries are used as they are."""
    global _VERIFYING
    if _VERIFYING:
        return
    try:
        from jax._src import lru_cache
    except ImportError:  # another JAX layout: JAX's cache as it is
        return
    cls = lru_cache.LRUCache
    if not all(hasattr(cls, k) for k in ("get", "put")):
        return
    get0, put0 = cls.get, cls.put

    def entry(self, key):
        # sealed entries under their own suffix: JAX's unsealed ones (another jaxftc version,
        # a plain JAX program sharing the folder) are neither read nor removed
        return Path(str(self.path)) / f"{key}{SEALED_SUFFIX}"

    def get(self, key):
        if getattr(self, "eviction_enabled", False):  # JAX's size account: its own entries
            return get0(self, key)
        path = entry(self, key)
        try:
            blob = path.read_bytes()
        except OSError:
            return None
        data = unseal(key, blob)
        if data is None:
            try:
                path.unlink()
            except OSError:
                pass
            damaged("xla", path)
        return data

    def put(self, key, value):
        if getattr(self, "eviction_enabled", False):
            return put0(self, key, value)
        path = entry(self, key)
        if path.exists() and get(self, key) is not None:
            return None  # a good entry of this key is there already
        write_atomic(path, seal(key, bytes(value)))
        return None

    cls.get, cls.put = get, put
    _VERIFYING = True


def _listener(event: str, **kwargs) -> None:
    if event == "/jax/compilation_cache/cache_hits":
        _STATS["hits"] += 1
    elif event == "/jax/compilation_cache/cache_misses":
        _STATS["misses"] += 1
    elif event == "/jax/compilation_cache/compile_requests_use_cache":
        _STATS["requests"] += 1


def _duration_listener(event: str, duration: float, **kwargs) -> None:
    name = _DURATIONS.get(event)
    if name is not None:
        _TIMES[name] += duration


def watch_cache() -> None:
    """Start counting persistent-cache hits and misses and the seconds spent tracing,
    lowering and compiling (:func:`cache_stats`); idempotent."""
    global _LISTENING
    verify_compile_cache()
    if not _LISTENING:
        import jax

        jax.monitoring.register_event_listener(_listener)
        jax.monitoring.register_event_duration_secs_listener(_duration_listener)
        _LISTENING = True


def cache_stats() -> dict:
    """``{"dir", "hits", "misses", "requests", "trace_s", "lower_s", "xla_compile_s",
    "traces"}`` of this process since :func:`watch_cache` (``dir`` None: the persistent
    compilation cache is off; ``traces``: the block programs loaded from, traced for and
    written to the trace store, :mod:`jaxftc.simulate.stored`). A hit is a program loaded from disk instead of compiled; the seconds are summed
    over every program, a study's small ones too (its realisation inputs and reductions) and
    those compiled in a background thread while another batch ran, so they do not add up to
    a study's ``compile_s`` (the time it waited for its batch programs)."""
    import jax

    return {"dir": jax.config.jax_compilation_cache_dir, **_STATS,
            **{k: round(v, 3) for k, v in _TIMES.items()}, "traces": dict(TRACE_STATS)}


def report() -> dict:
    """What ran where, for ``--json``: ``{"platform", "devices", "processes",
    "vector_width", "vector_width_source", "compile_cache": cache_stats()}`` (the vector
    width in bits XLA:CPU was asked for, None: XLA's default)."""
    import jax

    return {"platform": jax.default_backend(), "devices": jax.device_count(),
            "processes": jax.process_count(),
            "vector_width": SETTINGS.get("vector_width"),
            "vector_width_source": SETTINGS.get("vector_width_source", "default"),
            "compile_cache": cache_stats()}
