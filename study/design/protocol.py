"""Study protocols: TOML files in ``protocols/``, validated against ``data_schema/protocol.schema.json``.

A protocol names its scenes (scene files, relative to the protocol file), the two conditions
compared, the number of participant slots, the response keys, the instructions, the timing
and the seed; ``[datasets.<name>]`` says what each scan is and the size of its stand-in.
Beyond the schema the loader checks what a schema cannot:
scene files that exist and load, no scene twice, every dataset with exactly two scenes of
different settings, every scene with probes, and response keys that the participant's window
can produce (:data:`NAMED_KEYS` or one lower-case character; never ``escape``, which opens the
abort prompt), all different, and a continue key (``screens.continue_key``) of the same kind.
Optional: ``[practice] trials``, ``[breaks] every`` and the texts of ``[screens]`` (docs/study.md),
and ``[variance]``, the participant and scene SDs of simulated observers (docs/analysis.md, Power).
Any problem is one :class:`~thaumatrope.errors.InputError` line naming the file and the field.

>>> protocol = load_protocol("protocols/demo.toml")
>>> protocol.participants, protocol.conditions, [s.name for s in protocol.scenes]
(4, ('traditional', 'thaumatrope'), ['shells_A', 'shells_B', 'machined_part_A', 'machined_part_B'])
"""

from __future__ import annotations

import dataclasses
import hashlib
from dataclasses import dataclass
from pathlib import Path

from data_schema import validate
from renderer.inputs import parse_toml, read_bytes, read_text, regular_file_problem
from renderer.scene import Scene, load_scene
from thaumatrope.errors import InputError, one_line

#: The phantom a missing dataset's stand-in uses unless ``stand_in_phantom`` says otherwise.
DEFAULT_STAND_IN_PHANTOM = "shepp_logan"
#: Key names of more than one character that the window
#: (``study.presentation.display.KEY_NAMES``) produces for a response.
NAMED_KEYS = ("space", "return")
#: The key that opens the abort prompt during a session: never a response.
ABORT_KEY = "escape"


@dataclass(frozen=True)
class StudyScene:
    """One scene of a study: its name, dataset and setting labels, file and loaded scene."""

    name: str
    dataset: str
    setting: str
    path: Path
    scene: Scene


@dataclass(frozen=True)
class DatasetInfo:
    """What a dataset's volume is, and the phantom (and size) that stands in for it."""

    description: str
    stand_in_shape: tuple[int, int, int] | None
    stand_in_phantom: str


@dataclass(frozen=True)
class ObserverVariance:
    """SDs of the normal random intercepts of simulated observers (``[variance]``; 0 without it):
    on the log odds of a correct judgment, and on the cumulative-logit (latent) scale of the rating."""

    participant_sd_logit: float = 0.0
    scene_sd_logit: float = 0.0
    participant_sd_rating: float = 0.0
    scene_sd_rating: float = 0.0


@dataclass(frozen=True)
class Protocol:
    """A loaded, checked protocol. ``sha256`` covers the protocol file and its scene files."""

    name: str
    title: str
    path: Path
    text: str
    scene_texts: dict[str, str]
    sha256: str
    seed: int
    participants: int
    conditions: tuple[str, str]
    scenes: tuple[StudyScene, ...]
    rating_keys: tuple[str, ...]
    red_key: str
    green_key: str
    fixation_s: float
    max_viewing_s: float
    instructions: str
    datasets: dict[str, DatasetInfo]
    #: Stations (laptops) the slots are divided among, each a block of whole pairs (docs/study.md).
    stations: int = 1
    practice_trials: int = 0
    break_every: int = 0
    continue_key: str = "space"
    screens: dict[str, str] = dataclasses.field(default_factory=dict)
    #: After each practice trial's depth judgment, a screen says whether it was correct (``practice.feedback``).
    practice_feedback: bool = False
    practice_feedback_s: float = 1.0
    #: A font file tried first for every text screen (``screens.font``, relative to the protocol file).
    font: Path | None = None
    #: The refresh the study requires per eye (``timing.eye_hz``; the paper's 60 Hz): dropped frames count against it.
    eye_hz: float = 60.0
    variance: ObserverVariance = ObserverVariance()

    def datasets_in_order(self) -> list[str]:
        """Dataset labels in the order their first scene is listed."""
        return list(dict.fromkeys(scene.dataset for scene in self.scenes))

    def dataset_info(self, dataset: str) -> DatasetInfo:
        """``[datasets.<dataset>]``, or an empty entry (no description, no stand-in size)."""
        return self.datasets.get(dataset, DatasetInfo("", None, DEFAULT_STAND_IN_PHANTOM))


def load_protocol(path: str | Path) -> Protocol:
    """Read and check a protocol file and every scene file it names."""
    path = Path(path)
    raw = read_bytes(path, "protocol file")
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as error:
        raise InputError(one_line(f"{path}: cannot read protocol file ({error})")) from None
    document = parse_toml(text, path)
    _check_keys(document.get("responses"), path)  # before the schema, whose pattern would say less
    _check_continue_key(document.get("screens"), path)
    validate(document, "protocol", str(path))
    if document.get("stations", 1) > (document["participants"] + 1) // 2:
        raise InputError(
            f"{path}: stations: {document['stations']} stations for {document['participants']} slots; "
            "each station needs at least one pair of slots"
        )

    responses = document["responses"]

    scenes, scene_texts = _load_scenes(document["scenes"], path)
    _check_pairs(scenes, path)
    datasets = {}
    known = {scene.dataset for scene in scenes}
    for label, entry in document.get("datasets", {}).items():
        if label not in known:
            raise InputError(
                f"{path}: datasets.{label}: no scene of the protocol shows dataset {label!r} (known: "
                f"{', '.join(sorted(known))})"
            )
        shape = entry.get("stand_in_shape")
        datasets[label] = DatasetInfo(
            entry.get("description", ""),
            tuple(shape) if shape else None,
            entry.get("stand_in_phantom", DEFAULT_STAND_IN_PHANTOM),
        )

    digest = hashlib.sha256(raw)
    for relative, scene_text in scene_texts.items():
        digest.update(b"\0" + relative.encode() + b"\0" + scene_text.encode())
    return Protocol(
        name=document["name"],
        title=document.get("title", document["name"]),
        path=path,
        text=text,
        scene_texts=scene_texts,
        sha256=digest.hexdigest(),
        seed=document["seed"],
        participants=document["participants"],
        conditions=tuple(document["conditions"]),
        scenes=tuple(scenes),
        rating_keys=tuple(responses["rating_keys"]),
        red_key=responses["red_key"],
        green_key=responses["green_key"],
        fixation_s=float(document["timing"]["fixation_s"]),
        max_viewing_s=float(document["timing"]["max_viewing_s"]),
        eye_hz=float(document["timing"].get("eye_hz", 60.0)),
        instructions=document["instructions"].strip(),
        datasets=datasets,
        stations=document.get("stations", 1),
        practice_trials=document.get("practice", {}).get("trials", 0),
        break_every=document.get("breaks", {}).get("every", 0),
        continue_key=document.get("screens", {}).get("continue_key", "space"),
        screens={k: v.strip() for k, v in document.get("screens", {}).items() if k not in ("continue_key", "font")},
        practice_feedback=document.get("practice", {}).get("feedback", False),
        practice_feedback_s=float(document.get("practice", {}).get("feedback_s", 1.0)),
        font=_font_file(document.get("screens", {}).get("font"), path),
        variance=ObserverVariance(**{k: float(v) for k, v in document.get("variance", {}).items()}),
    )


def _font_file(name: str | None, path: Path) -> Path | None:
    """``screens.font`` as a path (relative to the protocol file), refused unless it is a font file."""
    if name is None:
        return None
    try:
        font = (path.parent / name).resolve()
        with font.open("rb") as handle:
            magic = handle.read(4)
    except (OSError, ValueError, RuntimeError) as error:  # ValueError: a NUL byte; RuntimeError: a link loop
        reason = getattr(error, "strerror", None) or error
        raise InputError(one_line(f"{path}: screens.font: cannot read {name!r} ({reason})")) from None
    if magic not in (b"\x00\x01\x00\x00", b"OTTO", b"true", b"ttcf"):
        raise InputError(f"{path}: screens.font: {font} is not a TrueType or OpenType font file (.ttf, .otf, .ttc)")
    return font


def key_problem(name: str) -> str | None:
    """Why the window can never report ``name`` as a response key (None: it can)."""
    if name.lower() == ABORT_KEY:
        return f"{name!r} is reserved: Escape opens the abort prompt during a session"
    if name in NAMED_KEYS or (len(name) == 1 and name.isprintable() and not name.isspace() and name == name.lower()):
        return None
    hint = "one lower-case character (e.g. 'r', '3') or " + " or ".join(map(repr, NAMED_KEYS))
    lower = name.lower()
    if lower != name and key_problem(lower) is None:
        hint = f"key names are lower-case: {lower!r}"
    elif name == " ":
        hint = "the space bar is 'space'"
    return f"{name!r} is not a key name the window produces ({hint})"


def _check_keys(responses: object, path: Path) -> None:
    """Every response key one the window produces, none twice (types are left to the schema)."""
    if not isinstance(responses, dict):
        return
    ratings = responses.get("rating_keys")
    fields = [(f"rating_keys.{i}", key) for i, key in enumerate(ratings)] if isinstance(ratings, list) else []
    fields += [(field, responses.get(field)) for field in ("red_key", "green_key")]
    seen: dict[str, str] = {}
    for field, key in fields:
        if not isinstance(key, str):
            continue
        if problem := key_problem(key):
            raise InputError(f"{path}: responses.{field}: {problem}")
        if key in seen:
            raise InputError(
                f"{path}: responses.{field}: key {key!r} is already responses.{seen[key]}: every key must be different"
            )
        seen[key] = field


def _check_continue_key(screens: object, path: Path) -> None:
    """``screens.continue_key`` is a key the window produces (it may also be a response key: the
    screens between trials take no response, the trial's screens no continue key)."""
    key = screens.get("continue_key") if isinstance(screens, dict) else None
    if isinstance(key, str) and (problem := key_problem(key)):
        raise InputError(f"{path}: screens.continue_key: {problem}")


def _load_scenes(entries: list[str], path: Path) -> tuple[list[StudyScene], dict[str, str]]:
    scenes, texts, seen_files, seen_names = [], {}, {}, {}
    for index, entry in enumerate(entries):
        where = f"{path}: scenes.{index}"
        try:
            file = (path.parent / entry).resolve()
        except (OSError, ValueError) as error:
            raise InputError(one_line(f"{where}: unknown scene: {entry[:80]!r} names no file ({error})")) from None
        if file in seen_files:
            raise InputError(
                f"{where}: {entry} is the same scene file as scenes.{seen_files[file]}: a scene is listed once"
            )
        seen_files[file] = index
        if (found := regular_file_problem(file)) == "not found":
            raise InputError(f"{where}: unknown scene: no scene file {entry} (looked for {file})")
        if found:
            raise InputError(one_line(f"{where}: {entry}: {found}"))
        try:
            scene = load_scene(file)
            texts[entry] = read_text(file, "scene file")
        except InputError as error:
            raise InputError(one_line(f"{where}: {error}")) from None
        except (OSError, UnicodeDecodeError) as error:
            raise InputError(one_line(f"{where}: cannot read {entry} ({error})")) from None
        if not scene.dataset or not scene.setting:
            raise InputError(
                f"{where}: {entry} names no dataset or no setting (a study pools scenes by dataset; "
                "settings are A and B)"
            )
        if scene.probes is None:
            raise InputError(f"{where}: {entry} has no [probes]: the depth judgment needs a red and a green probe")
        if scene.name in seen_names:
            raise InputError(
                f"{where}: scene name {scene.name!r} is already scenes.{seen_names[scene.name]}'s: each scene once"
            )
        seen_names[scene.name] = index
        scenes.append(StudyScene(scene.name, scene.dataset, scene.setting, file, scene))
    return scenes, texts


def _check_pairs(scenes: list[StudyScene], path: Path) -> None:
    """Each dataset has exactly two scenes, with different settings."""
    by_dataset: dict[str, list[StudyScene]] = {}
    for scene in scenes:
        by_dataset.setdefault(scene.dataset, []).append(scene)
    for dataset, members in by_dataset.items():
        names = ", ".join(s.name for s in members)
        if len(members) != 2:
            raise InputError(
                f"{path}: scenes: dataset {dataset!r} has {len(members)} scene(s) "
                f"({names}); each dataset needs exactly two (settings A and B)"
            )
        if members[0].setting == members[1].setting:
            raise InputError(
                f"{path}: scenes: both scenes of dataset {dataset!r} ({names}) "
                f"have setting {members[0].setting!r}; they need different settings"
            )
