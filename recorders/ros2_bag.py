"""Opening a ROS 2 bag of either storage plug-in (sqlite3 ``.db3`` or ``.mcap``) with rosbags.

A bag is a bare file, a folder with ``metadata.yaml`` (its split files in the
metadata's order, file compression included) or a folder of splits without
one (natural name order: ``_2`` before ``_10``). Each file is recognised by
its first bytes, not its suffix, so a file that is neither storage is named
for what it is. A bare ``.db3`` needs no ``metadata.yaml``: its own
``topics`` table says what it holds. Messages are decoded with the
definitions the bag carries where it has them (Iron and later, MCAP), over
the standard types of the bag's ROS distribution (Humble bags carry none;
Humble is assumed when the bag does not name its distribution). A type that
neither defines is reported, not fatal: the import decides what it needs.
"""

from __future__ import annotations

import re
import sqlite3
import struct
from collections.abc import Collection, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from types import TracebackType
from typing import Any

from doraemon_replay.errors import InputError
from doraemon_replay.files.inputs import check_input, open_input

ACCEPTED = ("accepted: a rosbag2 .db3 (sqlite3) or .mcap file, or a bag folder of them "
            "(with or without metadata.yaml)")
MCAP_MAGIC = b"\x89MCAP0\r\n"
SQLITE_MAGIC = b"SQLite format 3\x00"
ZSTD_MAGIC = b"\x28\xb5\x2f\xfd"
ROS1_MAGIC = b"#ROSBAG V2.0"
DEFAULT_DISTRO = "humble"
DISTROS = ("foxy", "galactic", "humble", "iron", "jazzy", "kilted")


@dataclass(frozen=True)
class Topic:
    """One topic of a bag, as its storage describes it."""

    name: str
    msgtype: str
    encoding: str  # the serialization format: "cdr" for every ROS 2 bag we can read
    count: int
    decodable: bool  # the bag defines the type (parsably), or the standard store has it
    standard: bool  # a type of the distribution's standard store (not a custom one)


@dataclass
class Bag:
    """An open bag: its files, storage, distribution, topics and a message stream."""

    path: Path
    files: list[Path]
    storage: str  # "sqlite3" or "mcap"
    distro: str
    distro_source: str  # where the distribution came from: "metadata.yaml", "the .db3", "assumed"
    topics: dict[str, Topic]
    notes: list[str] = field(default_factory=list)
    undecodable: dict[str, int] = field(default_factory=dict)  # topic -> messages that failed
    _readers: list[Any] = field(default_factory=list, repr=False)
    _store: Any = field(default=None, repr=False)

    def messages(self, topics: Collection[str], *, raw: Collection[str] = ()
                 ) -> Iterator[tuple[str, int, Any]]:
        """(topic, log time in ns, decoded message) of the named topics, file after file.

        Topics in ``raw`` come as their CDR bytes (:meth:`decode` them later, or
        not at all). A message that does not decode is counted in ``undecodable``
        and left out.
        """
        for reader in self._readers:
            conns = [c for c in reader.connections if c.topic in topics
                     and self.topics[c.topic].decodable]
            if not conns:
                continue
            try:
                for conn, log_time, data in reader.messages(conns):
                    if conn.topic in raw:
                        yield conn.topic, int(log_time), data
                        continue
                    msg = self.decode(conn.topic, data)
                    if msg is not None:
                        yield conn.topic, int(log_time), msg
            except InputError:
                raise
            except Exception as exc:  # storage errors (sqlite, mcap chunks) are of several types
                raise InputError(f"{self.path}: a damaged bag, reading stopped "
                                 f"({_one_line(exc)})") from None

    def decode(self, topic: str, data: bytes) -> Any | None:
        """A message of the topic from its CDR bytes; None (and counted) if it does not decode."""
        try:
            return self._store.deserialize_cdr(data, self.topics[topic].msgtype)
        except Exception:  # a damaged message or a definition that does not fit
            self.undecodable[topic] = self.undecodable.get(topic, 0) + 1
            return None

    def close(self) -> None:
        for reader in self._readers:
            try:
                reader.close()
            except Exception:  # closing a reader that failed half-way must not hide its error
                pass
        self._readers.clear()

    def __enter__(self) -> Bag:
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        self.close()


def open_bag(path: str | Path, *, distro: str | None = None) -> Bag:
    """Open a bag file or folder; ``distro`` overrides the distribution the bag names."""
    path = Path(path)
    if distro is not None and distro not in DISTROS:
        raise InputError(f"ROS distribution {distro!r} is not known; use one of {', '.join(DISTROS)}")
    if not path.exists():
        raise InputError(f"{path}: no such bag; {ACCEPTED}")
    check_input(path, folder_ok=True)
    if path.is_dir():
        files, storage, meta_distro = _folder(path)
    else:
        files, storage, meta_distro = [path], bag_kind(path), None
    for f in files:  # a FIFO among a folder's files would block its reader forever
        check_input(f)
    named = meta_distro or (_db3_distro(files[0]) if storage == "sqlite3" else None)
    if distro is not None:
        chosen, source = distro, "--ros-distro"
    elif named in DISTROS:
        chosen, source = str(named), ("metadata.yaml" if meta_distro else "the .db3")
    else:
        chosen, source = DEFAULT_DISTRO, "assumed"
    bag = Bag(path, files, storage, chosen, source, {})
    try:
        bag._readers = _readers(path, files, storage)
        bag._store, bag.topics = _types(bag._readers, chosen, bag.notes)
    except BaseException:
        bag.close()
        raise
    if source == "assumed":
        bag.notes.append(f"the bag names no ROS distribution ({named or 'none'}): standard types "
                         f"of {chosen} (--ros-distro to choose)")
    return bag


def cdr_header(data: bytes) -> tuple[int, str] | None:
    """(stamp in ns, frame_id) of a message that starts with a ``std_msgs/Header``, read from its
    CDR bytes without decoding the rest (an image's pixels); None if the bytes are too short."""
    if len(data) < 16:
        return None
    order = "<" if data[1] & 1 else ">"  # the encapsulation kind's low bit: little-endian
    sec, nanosec, n = struct.unpack_from(order + "iII", data, 4)
    if n == 0 or 16 + n > len(data):
        return None
    return sec * 1_000_000_000 + nanosec, bytes(data[16:16 + n - 1]).decode("utf-8", "replace")


def bag_kind(path: Path) -> str:
    """"mcap" or "sqlite3" for a rosbag2 storage file; otherwise say what the file is."""
    try:
        with open_input(path) as fh:
            head = fh.read(16)
    except OSError as exc:
        raise InputError(f"{path}: cannot be read ({exc.strerror})") from None
    if head.startswith(MCAP_MAGIC):
        profile, library = _mcap_header(path)
        if profile == "ros2":
            return "mcap"
        if library.startswith("doraemon-replay"):
            what = "one of our own logs already (eval, view and replay read it as it is)"
        else:
            what = f"an MCAP file from another tool (profile {profile!r}, library {library!r})"
    elif head.startswith(SQLITE_MAGIC):
        tables = _sqlite_tables(path)
        if {"messages", "topics"} <= tables:
            return "sqlite3"
        what = ("a SQLite database that is not a rosbag2 bag (its tables: "
                f"{', '.join(sorted(tables)) or 'none'}; a bag has topics and messages)")
    elif head.startswith(ROS1_MAGIC):
        what = "a ROS 1 bag (convert it first: rosbags-convert --src FILE.bag --dst FOLDER)"
    elif head.startswith(ZSTD_MAGIC):
        what = "a zstd-compressed file (name the bag folder, with its metadata.yaml, instead)"
    elif not head:
        what = "an empty file"
    else:
        what = "neither MCAP nor SQLite"
    raise InputError(f"{path}: {what}, not a ROS 2 bag; {ACCEPTED}")


def _mcap_header(path: Path) -> tuple[str, str]:
    from mcap.reader import make_reader

    try:
        with path.open("rb") as fh:
            header = make_reader(fh).get_header()
    except Exception:  # a header too damaged to read: the storage reader says more below
        return "ros2", ""
    return str(header.profile), str(header.library)


def _sqlite_tables(path: Path) -> set[str]:
    try:
        con = sqlite3.connect(f"{path.resolve().as_uri()}?mode=ro&immutable=1", uri=True)
        try:
            return {r[0] for r in con.execute("SELECT name FROM sqlite_master WHERE type='table'")}
        finally:
            con.close()
    except sqlite3.Error as exc:
        raise InputError(f"{path}: a damaged SQLite file ({exc}); not readable as a ROS 2 bag; "
                         f"{ACCEPTED}") from None


def _db3_distro(path: Path) -> str | None:
    """The distribution a .db3 names in its ``schema`` table (Humble and later write one)."""
    try:
        con = sqlite3.connect(f"{path.resolve().as_uri()}?mode=ro&immutable=1", uri=True)
        try:
            row = con.execute("SELECT ros_distro FROM schema").fetchone()
        finally:
            con.close()
    except sqlite3.Error:  # Foxy and Galactic bags have no schema table
        return None
    return str(row[0]) if row and row[0] else None


def _natural(path: Path) -> list[Any]:
    return [int(p) if p.isdigit() else p for p in re.split(r"(\d+)", path.name)]


def _folder(path: Path) -> tuple[list[Path], str, str | None]:
    meta = path / "metadata.yaml"
    if meta.exists():
        import yaml

        check_input(meta)

        if not meta.is_file():
            raise InputError(f"{meta}: not a file (a rosbag2 metadata.yaml is one); move it "
                             "aside to read the folder's files as they are")
        try:
            info = yaml.safe_load(meta.read_text(encoding="utf-8"))["rosbag2_bagfile_information"]
            storage = str(info["storage_identifier"])
            files = [path / Path(f).name for f in info["relative_file_paths"]]
            missing = [f.name for f in files if not f.exists()]
            distro = info.get("ros_distro")
        except OSError as exc:
            raise InputError(f"{meta}: cannot be read ({exc.strerror or exc})") from None
        except (yaml.YAMLError, KeyError, TypeError, AttributeError, ValueError,
                RecursionError) as exc:
            raise InputError(f"{meta}: not a rosbag2 metadata.yaml ({_one_line(exc)}); move it "
                             "aside to read the folder's files as they are") from None
        if storage not in ("sqlite3", "mcap"):
            raise InputError(f"{meta}: storage {storage!r} cannot be read; {ACCEPTED}")
        if not files:
            raise InputError(f"{meta}: names no bag files (relative_file_paths is empty)")
        if missing:
            raise InputError(f"{meta}: the bag's files {', '.join(missing)} are missing")
        return files, storage, str(distro) if distro else None
    files = sorted([*path.glob("*.db3"), *path.glob("*.mcap")], key=_natural)
    if not files:
        raise InputError(f"{path}: a folder with no .db3 or .mcap files, not a ROS 2 bag; "
                         f"{ACCEPTED}")
    kinds = {bag_kind(f) for f in files}
    if len(kinds) > 1:
        raise InputError(f"{path}: a folder with both .db3 and .mcap files; name one of them")
    return files, kinds.pop(), None


def _one_line(exc: BaseException) -> str:
    """An exception as one line: a YAML error's problem and where, not its 4-line excerpt."""
    problem = getattr(exc, "problem", None)
    mark = getattr(exc, "problem_mark", None)
    if problem and mark is not None:
        return f"{type(exc).__name__}: {problem} at line {mark.line + 1}, column {mark.column + 1}"
    text = " ".join(str(exc).split())
    return f"{type(exc).__name__}: {text[:160]}" if text else type(exc).__name__


def _readers(path: Path, files: list[Path], storage: str) -> list[Any]:
    from rosbags.rosbag2.reader import DirectoryReader
    from rosbags.rosbag2.storage_mcap import McapReader
    from rosbags.rosbag2.storage_sqlite3 import Sqlite3Reader

    # A folder with metadata.yaml is read as rosbag2 itself reads it (split order, compression);
    # bare files and folders without one file by file, with the same storage readers.
    try:
        if path.is_dir() and (path / "metadata.yaml").exists():
            todo: list[Any] = [DirectoryReader(path)]
        else:
            plugin = McapReader if storage == "mcap" else Sqlite3Reader
            todo = [plugin(f) for f in files]
    except Exception as exc:  # rosbags reads metadata.yaml itself here, with its own errors
        raise InputError(f"{path}: cannot be read as a ROS 2 bag ({_one_line(exc)})") from None
    opened: list[Any] = []
    for reader in todo:
        try:
            reader.open()
        except Exception as exc:  # rosbags raises ReaderError, apsw errors, OSError, ...
            for r in opened:
                r.close()
            where = getattr(reader, "path", path)
            hint = ("; if it is truncated, try 'mcap recover' from the mcap CLI"
                    if storage == "mcap" else "")
            raise InputError(f"{where}: cannot be read as a ROS 2 bag ({_one_line(exc)}){hint}"
                             ) from None
        opened.append(reader)
    return opened


# Type stores built from a bag's definitions over a distribution's, by the definitions' text:
# parsing them and building a store takes a quarter of a second (and its decoders compile on
# first use), and the bags of one robot, read one after the other, carry the same definitions.
_STORES: dict[tuple[str, str], tuple[Any, set[str], str]] = {}


def _types(readers: list[Any], distro: str, notes: list[str]) -> tuple[Any, dict[str, Topic]]:
    """A type store (the bag's definitions over the distribution's) and the bag's topics."""
    from rosbags.typesys import Stores, get_typestore

    standard = get_typestore(Stores[f"ROS2_{distro.upper()}"])
    conns = [c for r in readers for c in r.connections]
    key = (distro, repr(sorted({(c.msgtype, str(c.msgdef.format), c.msgdef.data)
                                for c in conns})))
    if key in _STORES:
        store, broken, failed = _STORES[key]
    else:
        store, broken, failed = _store(conns, standard, distro)
        if len(_STORES) >= 8:
            _STORES.clear()
        _STORES[key] = store, broken, failed
    if failed:
        notes.append(failed)
    if broken:
        notes.append(f"definitions the bag carries that cannot be parsed: {', '.join(sorted(broken))}")
    topics: dict[str, Topic] = {}
    for conn in conns:
        have = topics.get(conn.topic)
        count = conn.msgcount + (have.count if have else 0)
        topics[conn.topic] = Topic(conn.topic, conn.msgtype, conn.ext.serialization_format, count,
                                   conn.msgtype in store.fielddefs,
                                   conn.msgtype in standard.fielddefs)
    return store, dict(sorted(topics.items()))


def _store(conns: list[Any], standard: Any, distro: str) -> tuple[Any, set[str], str]:
    """The type store of the bag's own definitions over the standard ones; the types whose
    definitions do not parse; a note when they do not register together (else "")."""
    from rosbags.interfaces import MessageDefinitionFormat
    from rosbags.typesys import Stores, get_types_from_idl, get_types_from_msg, get_typestore

    own: dict[str, Any] = {}
    broken: set[str] = set()
    for conn in conns:
        fmt, text = conn.msgdef.format, conn.msgdef.data
        if fmt == MessageDefinitionFormat.NONE or conn.msgtype in own or conn.msgtype in broken:
            continue
        try:
            if fmt == MessageDefinitionFormat.MSG:
                own.update(get_types_from_msg(text, conn.msgtype))
            else:
                sep = "=" * 80 + "\n"
                parts = text.split(sep)[1:] if text.startswith(f"{sep}IDL: ") else [f"x\n{text}"]
                for part in parts:
                    own.update(get_types_from_idl(part.split("\n", 1)[1]))
        except Exception:  # a custom definition the parser refuses must not stop the import
            broken.add(conn.msgtype)
    if not own:
        return standard, broken, ""
    store = get_typestore(Stores.EMPTY)
    try:
        store.register({**standard.fielddefs, **own})
    except Exception as exc:  # definitions that contradict each other
        return standard, broken, (f"the bag's message definitions do not register ({exc}); "
                                  f"standard types of {distro} used")
    return store, broken, ""
