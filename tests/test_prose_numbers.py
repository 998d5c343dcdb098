"""Every number in the docs' prose is one that a committed result JSON holds, as it is quoted.

The prose of README.md and docs/*.md is their text outside the generated ``<!-- table:NAME -->``
blocks (``test_doc_tables.py`` checks those against their JSON), outside fenced and inline code
(commands, paths, names, quoted output) and outside link targets and comments. Each number in it
must equal, rounded to the decimals it is quoted with, a number of its section's sources:

- a section runs from a heading of level 1 to 3 to the next one;
- its sources are the ``docs/results/*.json`` files it names anywhere (in prose, code or a
  table's command line) and those its generated tables render from, the numbers of those tables
  as rendered (a renderer derives some columns, such as ratios) and of the output it quotes in
  fenced code; a section that names no result file is checked against all of them;
- a number inside a JSON string counts (printed claim lines and run notes are committed text);
- a unit lets the JSON value match converted: ``20 %`` matches 0.2 or 20, ``6.5 min`` 390 s,
  ``65 ms`` 0.065 s; signs are ignored, since the prose writes differences either way round.

The scoping is what gives the check its teeth: some number of some result JSON rounds to most
three-decimal values below 1, so a wrong figure checked against all of them would mostly pass.
Even scoped, a last digit off by one can meet another figure of the same run: the check catches
a stale or invented passage, not every slip of one digit.

A number that fails is a constant on :data:`ALLOWED` (each with its reason) or a defect: name
the JSON it comes from in its section, move the figure into the JSON of the run that measured
it, or delete it.
"""

from __future__ import annotations

import bisect
import functools
import json
import re
import tempfile
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

from gp2.experiments.doc_tables import BLOCK, TABLES
from gp2.tables import doc_files

ROOT = Path(__file__).resolve().parents[1]
RESULTS = ROOT / "docs" / "results"

ALLOWED: list[tuple[str, str]] = [
    (r"\b\d{4}-\d{2}-\d{2}\b|\b\d{2}:\d{2} UTC\b", "the date and time of a run"),
    (r"\b(?:CVPR|ICCV|ECCV|NeurIPS)[ -]\d{4}\b", "a paper's venue and year"),
    (r"§\d+(?:\.\d+)*", "a section number"),
    (r"(?m)^#{1,6} \d+\.|^ *\d+\. ", "a heading's or a numbered list item's number"),
    (r"Paper targets \(Table 1,.*?0\.140\.", "the GP² paper's Table 1 (docs/design.md §6)"),
    (r"\(654 official test images\)|official 654-image split", "NYU v2's published test split"),
    (r"the 1,815 frames of Li et al\.|1,064 frames of the\s+training set", "published test sets"),
    (r"channels \[\d+(?:, \d+)+\]", "an encoder's level widths, as timm and the GP² code define"),
    (r"exits 143 / 130", "the exit codes of SIGTERM and SIGINT (128 + signal number)"),
    (r"\b160 characters\b", "gp2.errors.MAX_SHOWN_CHARS, the cap on user data in a message"),
    (r"\(degrees, in \(0, 180\)\)", "the range of a field of view"),
    (r"\b\d+-bit\b", "a file format's bit depth"),
    (r"meet at 90°|minus 90°", "the definition of a right angle"),
    (
        r"field of view 40–100°|scenes' 40–100° need .*? from 0\.63 up to",
        "the synthetic scenes' "
        "field-of-view prior (gp2/data/synthetic) and the focal ratio it needs from a 60° start, "
        "tan 20° / tan 30° = 0.63",
    ),
]
"""``(regex, reason)``: numbers inside a match (over a document's whole prose) are not checked."""

UNIT_SCALES: dict[str, tuple[float, ...]] = {
    "%": (1.0, 100.0),
    "min": (1.0, 1 / 60),
    "h": (1.0, 1 / 3600),
    "ms": (1.0, 1000.0),
}
"""A prose number's unit -> the factors a JSON value may be multiplied by to match it."""

NUMBER = re.compile(
    r"(?<![\w.])(?<![^\W\d]-)(?P<int>\d{1,3}(?:(?:,|[ \u00a0\u202f])\d{3})+(?!\d)|\d+)"
    r"(?P<frac>\.\d+)?(?!\w|\.\d)"
)
UNIT = re.compile(r" ?(?:[–→-] ?[\d.]+ ?)?(?P<unit>%|min(?:utes?)?\b|ms\b|h(?:ours?)?\b)")
FENCE = re.compile(r"^ *(?:```|~~~).*?^ *(?:```|~~~) *$", re.S | re.M)
HIDDEN = re.compile(r"`(?:[^`\n]|\n(?! *\n))*`|\]\([^)\n]*\)|<!--.*?-->|https?://\S+", re.S)
HEADING = re.compile(r"^#{1,3} ", re.M)
JSON_NAME = re.compile(r"[\w.-]+\.json")
ANY_NUMBER = re.compile(r"\d+(?:\.\d+)?")


@dataclass(frozen=True)
class Unsourced:
    """A prose number that its section's sources do not hold: where it is and what it says."""

    line: int
    text: str
    context: str

    def where(self, doc: str) -> str:
        return f"{doc}:{self.line}: {self.text!r} in {self.context!r}"


def blank(text: str, pattern: re.Pattern[str]) -> str:
    """``text`` with every match of ``pattern`` replaced by spaces, its newlines kept."""
    return pattern.sub(lambda m: re.sub(r"[^\n]", " ", m.group()), text)


def prose(text: str) -> str:
    """A markdown document's prose, all else blanked, so that every line keeps its number."""
    for pattern in (BLOCK, FENCE, HIDDEN):
        text = blank(text, pattern)
    return text


def walk(value) -> Iterator[float]:
    """The magnitudes of every number in a JSON value, in strings too."""
    if isinstance(value, dict):
        for item in value.values():
            yield from walk(item)
    elif isinstance(value, list):
        for item in value:
            yield from walk(item)
    elif isinstance(value, str):
        yield from (float(m.group()) for m in ANY_NUMBER.finditer(value))
    elif isinstance(value, (int, float)) and not isinstance(value, bool):
        yield abs(float(value))


@functools.cache
def json_numbers(path: Path) -> tuple[float, ...]:
    return tuple(walk(json.loads(path.read_text(encoding="utf-8"))))


@functools.cache
def table_sources(name: str, results_dir: Path) -> frozenset[str]:
    """The result files table ``name`` renders from: render it in an empty folder, adding each
    file its renderer reports missing (``gp2.tables.load_results``' message) until it renders."""
    found: set[str] = set()
    with tempfile.TemporaryDirectory() as tmp:
        while True:
            try:
                TABLES.get(name)(Path(tmp))
                return frozenset(found)
            except FileNotFoundError as err:
                missing = re.match(r"(.+): no such result file", str(err))
                assert missing, f"table {name}: unexpected error {err}"
                file = Path(missing[1]).name
                if file in found or not (results_dir / file).is_file():
                    return frozenset(found | {file})  # test_doc_tables reports it missing
                found.add(file)
                (Path(tmp) / file).symlink_to(results_dir / file)


def cited(section: str, results_dir: Path) -> list[Path]:
    """The result files a section names or renders tables from; all of them if it cites none."""
    named = {m.group() for m in JSON_NAME.finditer(section)}
    for block in BLOCK.finditer(section):
        named |= table_sources(block["name"], results_dir)
    files = sorted(results_dir / n for n in named if (results_dir / n).is_file())
    return files or sorted(results_dir.glob("*.json"))


def sources(section: str, results_dir: Path) -> list[float]:
    """The sorted numbers a section may quote: its result files', its rendered tables' and the
    output it quotes in fenced code."""
    shown = [m["body"] for m in BLOCK.finditer(section)] + FENCE.findall(section)
    quoted = [abs(float(m.group())) for text in shown for m in ANY_NUMBER.finditer(text)]
    return sorted([x for f in cited(section, results_dir) for x in json_numbers(f)] + quoted)


def sections(text: str) -> list[tuple[int, int]]:
    """``(start, end)`` of each section of ``text``: a heading of level 1 to 3 and its text."""
    starts = sorted({0, *(m.start() for m in HEADING.finditer(text))})
    return list(zip(starts, starts[1:] + [len(text)]))


def held(value: float, decimals: int, scales: tuple[float, ...], numbers: list[float]) -> bool:
    """Whether a number times one of ``scales`` rounds to ``value`` at ``decimals`` decimals."""
    half = 0.5 * 10.0**-decimals * (1 + 1e-9)
    for scale in scales:
        i = bisect.bisect_left(numbers, (value - half) / scale)
        if i < len(numbers) and numbers[i] * scale <= value + half:
            return True
    return False


def quoted(match: re.Match[str], line: str) -> tuple[float, int, tuple[float, ...]]:
    """A prose number's value, its decimals and the scales its unit allows."""
    unit = UNIT.match(line, match.end())
    scales = UNIT_SCALES[re.sub(r"(?<=.)(?:utes?|ours?)$", "", unit["unit"])] if unit else (1.0,)
    value = float(re.sub(r"\D", "", match["int"]) + (match["frac"] or ""))
    return value, len(match["frac"]) - 1 if match["frac"] else 0, scales


def unsourced(text: str, results_dir: Path = RESULTS) -> list[Unsourced]:
    """Every number in ``text``'s prose that its section's sources do not hold, in order."""
    text_prose = prose(text)
    allowed = [m.span() for p, _ in ALLOWED for m in re.finditer(p, text_prose, re.S)]
    found = []
    for start, end in sections(text_prose):
        numbers = sources(text[start:end], results_dir)
        offset = start
        for line in text_prose[start:end].splitlines(keepends=True):
            for m in NUMBER.finditer(line):
                at = offset + m.start()
                if any(a <= at < b for a, b in allowed) or held(*quoted(m, line), numbers):
                    continue
                context = line[max(0, m.start() - 40) : m.end() + 40].strip()
                found.append(Unsourced(text.count("\n", 0, at) + 1, m.group(), context))
            offset += len(line)
    return found


def failures(docs: dict[str, str]) -> list[str]:
    """``doc:line: number in context`` for every unsourced number of ``{name: text}``."""
    return [bad.where(name) for name, text in docs.items() for bad in unsourced(text)]


def real_docs() -> dict[str, str]:
    return {str(p.relative_to(ROOT)): p.read_text(encoding="utf-8") for p in doc_files(ROOT)}


def test_every_prose_number_is_held_by_its_sections_result_json():
    bad = failures(real_docs())
    assert not bad, (
        f"{len(bad)} prose numbers that no result JSON of their section holds (name the JSON "
        "in the section, move the figure into the JSON of the run that measured it, or delete "
        "it; a constant goes on ALLOWED with its reason):\n" + "\n".join(bad)
    )


def planted(text: str, start: int, results_dir: Path = RESULTS) -> tuple[str, str]:
    """``text`` with the prose number at ``start`` moved up by the fewest units of its last
    place that put it a whole unit away from every number its section's sources hold."""
    section = next(text[a:b] for a, b in sections(prose(text)) if a <= start < b)
    numbers = sources(section, results_dir)
    line = prose(text)[text.rfind("\n", 0, start) + 1 :]
    match = NUMBER.match(line, start - text.rfind("\n", 0, start) - 1)
    value, decimals, scales = quoted(match, line)
    unit = 10.0**-decimals
    for k in range(1, 1000):
        wrong = round(value + k * unit, decimals)
        if all(abs(x * f - wrong) > unit for x in numbers for f in scales):
            new = f"{wrong:.{decimals}f}"
            return text[:start] + new + text[start + len(match.group()) :], new
    raise AssertionError(f"no wrong value found for {match.group()}")


def checked_numbers(text: str, decimals: int) -> list[int]:
    """Offsets of the prose numbers the check accepts, quoted with at least ``decimals``."""
    bad = {(b.line, b.text) for b in unsourced(text)}
    return [
        m.start()
        for m in NUMBER.finditer(prose(text))
        if len(m["frac"] or ".") - 1 >= decimals
        and (text.count("\n", 0, m.start()) + 1, m.group()) not in bad
    ]


def test_planted_wrong_numbers_are_all_reported_with_their_file_and_line():
    docs = real_docs()
    before = set(failures(docs))
    wanted = []
    plants = (("docs/benchmarks.md", 0), ("docs/benchmarks.md", -1), ("docs/design.md", 0))
    for name, pick in plants:
        text = docs[name]
        start = checked_numbers(text, 2)[pick]
        docs[name], new = planted(text, start)
        wanted.append(f"{name}:{text.count(chr(10), 0, start) + 1}: {new!r}")
    after = [f for f in failures(docs) if f not in before]
    assert len(after) == 3, after
    for line, want in zip(sorted(after), sorted(wanted)):
        assert line.startswith(want), (line, want)


def write_results(folder: Path, **files) -> Path:
    for name, content in files.items():
        (folder / f"{name}.json").write_text(json.dumps(content), encoding="utf-8")
    return folder


def test_numbers_match_at_their_precision_with_units_and_outside_code(tmp_path):
    results = write_results(tmp_path, run={"delta": 0.12841, "wall_s": 391.46, "ratio": 0.2,
                                           "printed": "FAIL: 2.11x the reference"})  # fmt: skip
    text = (
        "GP² scores 0.128, or 0.13, or 0.1284, in 6.5 min at 20 % UTS: 2.11× the reference.\n"
        "Wrong: 0.127, 6.4 min, 30 %, 10 000 rooms, 1,815 frames.\n"
        "Not read: `0.999`, torch 2.14.1, §3, iBims-1, 2026-12-17, [x](a/0.999.png), 16-bit.\n"
        "```\n0.999\n```\n"
    )
    assert [(b.line, b.text) for b in unsourced(text, results)] == [
        (2, "0.127"), (2, "6.4"), (2, "30"), (2, "10 000"), (2, "1,815"),
    ]  # fmt: skip


def test_a_section_is_checked_against_the_results_it_cites(tmp_path):
    results = write_results(tmp_path, a={"x": 0.5}, b={"x": 0.25})
    text = (
        "# Top\nNames nothing: 0.5 and 0.25 pass.\n"
        "## A\nFrom `a.json`: 0.5 passes, 0.25 does not.\n"
        "### B\nFrom b.json: 0.25 passes, 0.5 does not; quoted output counts:\n"
        "```\nprinted 0.75\n```\n0.75 passes.\n"
    )
    assert [(b.line, b.text) for b in unsourced(text, results)] == [(4, "0.25"), (6, "0.5")]


def test_a_tables_sources_are_the_files_its_renderer_reads():
    assert table_sources("ablation", RESULTS) == {"ablation.json"}
    assert table_sources("latency", RESULTS) == {"latency.json"}


def test_every_allowed_constant_is_used_somewhere():
    texts = [prose(text) for text in real_docs().values()]
    unused = [why for regex, why in ALLOWED if not any(re.search(regex, t, re.S) for t in texts)]
    assert not unused, f"ALLOWED entries no doc needs any more (remove them): {unused}"
