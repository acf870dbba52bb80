"""The JSON Schemas of ``data_schema/``, and checks of documents and table rows against them.

Every schema has an ``$id`` under ``https://thaumatrope.invalid/schema/``, so a ``$ref`` into
another file (``trial.schema.json#/properties/onset_s``) resolves among the folder's files.
A table (CSV, TSV) is checked row by row, each row an object of its columns; its cells are
text, so :func:`typed_cell` first gives each the JSON type its column's schema states
(:func:`read_table` does both steps for a file). A string column that holds JSON text (the
study database's) says so with ``contentMediaType`` and ``contentSchema``, which the
validator here asserts.
"""

from __future__ import annotations

import json
import math
import re
from functools import cache
from pathlib import Path

import jsonschema
from referencing import Registry, Resource
from referencing.jsonschema import DRAFT202012

from thaumatrope.errors import InputError

SCHEMA_DIR = Path(__file__).resolve().parent
#: The longest validator message quoted in a problem, characters (its middle is cut): a message
#: quotes the value it refuses, and a value may be a 5000-point transfer function.
MAX_MESSAGE = 300
#: Text a number cell may hold: a JSON number (ASCII digits), inf or nan, ASCII spaces around.
NUMBER_TEXT = re.compile(
    r"\s*[-+]?(([0-9]+(\.[0-9]*)?|\.[0-9]+)([eE][-+]?[0-9]+)?|inf(inity)?|nan)\s*", re.IGNORECASE | re.ASCII
)
INTEGER_TEXT = re.compile(r"\s*[-+]?[0-9]{1,4300}\s*", re.ASCII)  # 4300: int()'s limit of digits


@cache
def schema(name: str) -> dict:
    """A JSON Schema from ``data_schema/`` (``name``: the file name before ``.schema.json``)."""
    return json.loads((SCHEMA_DIR / f"{name}.schema.json").read_text())


def _checked_form(name: str) -> dict:
    """The schema without its ``$schema`` (every file is Draft 2020-12, which the test suite
    checks): a reference into a file that names its dialect would make jsonschema switch to
    its stock validator there, which does not assert ``contentSchema``."""
    return {key: value for key, value in schema(name).items() if key != "$schema"}


@cache
def _registry() -> Registry:
    """Every schema of ``data_schema/``, by its ``$id``."""
    names = sorted(p.name.removesuffix(".schema.json") for p in SCHEMA_DIR.glob("*.schema.json"))
    resources = (Resource(contents=_checked_form(n), specification=DRAFT202012) for n in names)
    return Registry().with_resources((resource.contents["$id"], resource) for resource in resources)


def _json_text(checker, content_schema: dict, instance, subschema: dict):
    """``contentSchema`` asserted: a string of ``contentMediaType`` application/json (a JSON text
    column of the study database) must decode, and its value match ``content_schema``."""
    if subschema.get("contentMediaType") != "application/json" or not isinstance(instance, str):
        return
    try:
        decoded = json.loads(instance)
    except ValueError as error:
        yield jsonschema.ValidationError(f"is not JSON text ({error})")
        return
    found = _non_finite(decoded)  # Python's json reads NaN and Infinity
    if found is not None:
        yield jsonschema.ValidationError(f"JSON text holds {found[1]} at {'.'.join(map(str, found[0])) or 'its top'}")
        return
    yield from checker.descend(decoded, content_schema)


def _is_integer(checker, instance) -> bool:
    """An integer is written as one: JSON Schema's own check also passes ``64.0``, which the
    platform's readers would then carry as a float into sizes, counts and ranges."""
    return isinstance(instance, int) and not isinstance(instance, bool)


#: Draft 2020-12, with ``contentSchema`` asserted instead of only annotated, and ``integer``
#: meaning a number written as an integer (``64``, not ``64.0``).
Validator = jsonschema.validators.extend(
    jsonschema.Draft202012Validator,
    {"contentSchema": _json_text},
    type_checker=jsonschema.Draft202012Validator.TYPE_CHECKER.redefine("integer", _is_integer),
)


def validator(name: str) -> jsonschema.Draft202012Validator:
    """A validator of the schema ``name`` that resolves references to the other schemas (and
    checks JSON text against its ``contentSchema``); ``NAME#DEF``: the schema's ``$defs`` entry
    ``DEF`` (``study_database#key_event``: one row of that table)."""
    name, _, definition = name.partition("#")
    if definition:
        return Validator({"$ref": f"{schema(name)['$id']}#/$defs/{definition}"}, registry=_registry())
    return Validator(_checked_form(name), registry=_registry())


def problem(document: dict | list, schema_name: str, infinite_ok: bool = False) -> str | None:
    """The first problem of ``document`` against the schema ``schema_name`` as ``<field>: <what>``,
    or None when it passes.

    A NaN or an infinity anywhere is a problem too: JSON Schema's bounds let them through
    (every comparison with NaN is false), and no field of the platform's input files means
    either. The analysis tables write an unbounded one-sided interval as ``inf``: they are
    checked with ``infinite_ok`` (a NaN is still refused: these files write a missing value as
    empty).
    """
    where = _non_finite(document, infinite_ok)  # first: a bound's message would hide what is wrong with inf
    if where is not None:
        return f"{'.'.join(map(str, where[0]))}: must be a finite number, got {where[1]}"
    errors = sorted(validator(schema_name).iter_errors(document), key=lambda e: list(e.absolute_path))
    if errors:
        error = jsonschema.exceptions.best_match(errors[:1])  # inside a oneOf: the branch that nearly fitted
        message = error.message
        types = error.validator_value if error.validator == "type" else ()
        if "integer" in types and isinstance(error.instance, float) and error.instance.is_integer():
            message = f"must be written as an integer, got {error.instance!r}"
        if len(message) > MAX_MESSAGE:  # both ends kept: the value quoted, then what is wrong with it
            half = MAX_MESSAGE // 2
            message = f"{message[:half]} ...({len(message) - MAX_MESSAGE} characters)... {message[-half:]}"
        return f"{'.'.join(str(p) for p in error.absolute_path) or '(top level)'}: {message}"
    return None


def validate(document: dict | list, schema_name: str, source: str, infinite_ok: bool = False) -> None:
    """Raise :class:`InputError` naming ``source`` and the :func:`problem`, if there is one."""
    found = problem(document, schema_name, infinite_ok)
    if found is not None:
        raise InputError(f"{source}: {found}")


def _non_finite(value, infinite_ok: bool = False, path: tuple = ()) -> tuple[tuple, float] | None:
    """The path and value of the first NaN (or, unless ``infinite_ok``, infinite number) in a
    parsed document, or None."""
    if isinstance(value, float) and (math.isnan(value) or (math.isinf(value) and not infinite_ok)):
        return path, value
    items = value.items() if isinstance(value, dict) else enumerate(value) if isinstance(value, list) else ()
    for key, item in items:
        found = _non_finite(item, infinite_ok, (*path, key))
        if found is not None:
            return found
    return None


def column_types(spec: dict) -> list[str]:
    """The JSON types a column's schema allows: its ``type``, else those of its ``enum`` or
    ``const`` values, else text."""
    types = spec.get("type")
    if types is not None:
        return [types] if isinstance(types, str) else list(types)
    values = spec.get("enum", [spec["const"]] if "const" in spec else None)
    if values is None:
        return ["string"]
    kinds = {bool: "boolean", int: "integer", float: "number", str: "string", type(None): "null"}
    return sorted({kinds.get(type(v), "string") for v in values})


def typed_cell(value: object, spec: dict) -> object:
    """A CSV, TSV or SQLite cell as the JSON type its column's schema states; left as is when it
    cannot be (so that the schema check names it). None and NaN are null."""
    if value is None or (isinstance(value, float) and math.isnan(value)):
        return None
    types = column_types(spec)
    if "boolean" in types:
        if isinstance(value, str) and value in ("True", "False", "true", "false"):
            return value.lower() == "true"
        if isinstance(value, (bool, int)) and not isinstance(value, float) and int(value) in (0, 1):
            return bool(value)
        return value
    if {"integer", "number"} & set(types) and isinstance(value, str):
        if "integer" in types and INTEGER_TEXT.fullmatch(value):
            return int(value)  # exact, however large
        if not NUMBER_TEXT.fullmatch(value):
            return value  # "1_0", non-ASCII digits: text, which the schema check names
        number = float(value)
        if math.isinf(number) and "inf" not in value.lower():
            return value  # a finite number too large for a float: not an infinity
        value = number
    if "integer" in types:
        if isinstance(value, float) and value.is_integer():
            return int(value)
        return int(value) if isinstance(value, int) else value
    if "number" in types:
        return float(value) if isinstance(value, (int, float)) else value
    return str(value) if isinstance(value, (int, float)) else value


def column_schema(schema_name: str, column: str) -> dict:
    """The schema of one column of the row schema ``schema_name``: its property, else a matching
    pattern's, else ``additionalProperties`` (else any text); references followed, and of an
    ``anyOf`` the first alternative that is not null."""
    row_schema = schema(schema_name)
    spec = row_schema.get("properties", {}).get(column)
    if spec is None:
        patterns = row_schema.get("patternProperties", {})
        spec = next((s for pattern, s in patterns.items() if re.search(pattern, column)), None)
    if spec is None:
        extra = row_schema.get("additionalProperties")
        spec = extra if isinstance(extra, dict) else {}
    resolver = _registry().resolver(base_uri=row_schema["$id"])
    while "$ref" in spec or "anyOf" in spec:  # anyOf: its first alternative that is not null (a cell's type)
        if "anyOf" in spec:
            spec = next((a for a in spec["anyOf"] if a != {"type": "null"}), {})
            continue
        found = resolver.lookup(spec["$ref"])
        spec, resolver = found.contents, found.resolver
    return spec


def read_table(path: Path, schema_name: str, separator: str = ",", missing: tuple[str, ...] = ("",)) -> list[dict]:
    """The rows of a CSV or TSV file, each cell typed by the row schema ``schema_name``
    (``missing``: the cells that are null, e.g. BIDS's ``n/a``)."""
    import pandas as pd  # here: the scene loader imports this module, and a render needs no pandas

    table = pd.read_csv(path, sep=separator, dtype=object, keep_default_na=False, na_values=list(missing))
    specs = {column: column_schema(schema_name, column) for column in table.columns}
    return [
        {column: typed_cell(None if value is pd.NA else value, specs[column]) for column, value in record.items()}
        for record in table.to_dict(orient="records")
    ]


def validate_table(path: Path, schema_name: str, separator: str = ",", missing: tuple[str, ...] = ("",)) -> list[dict]:
    """Check every row of a written table against ``schema_name`` (InputError naming the row);
    return the typed rows. Infinities pass (an unbounded one-sided interval is ``inf``), NaN does not."""
    rows = read_table(path, schema_name, separator, missing)
    for number, row in enumerate(rows, start=1):
        validate(row, schema_name, f"{path}: row {number}", infinite_ok=True)
    return rows
