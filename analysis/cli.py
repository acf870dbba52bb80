"""The analysis commands: ``analyze``, ``power`` and ``check`` (in the table of ``thaumatrope.cli``)."""

from __future__ import annotations

import dataclasses
from pathlib import Path

from thaumatrope.arguments import seed
from thaumatrope.errors import InputError


def register_analyze(commands) -> None:
    """``thaumatrope analyze DATA [DATA ...] --out DIR`` and ``thaumatrope analyze --paper-check``."""
    parser = commands.add_parser(
        "analyze",
        help="the paper's Tables 2-5 and Figs. 8-11 from trial data, with effect sizes, models and report.html",
        description=(
            "Analyse study databases or CSV exports: Tables 2-5 (CSV, Markdown, LaTeX), Figs. 8-11 (PNG, SVG), "
            "paired tests, mixed models, speed-accuracy, and report.html. --paper-check recomputes the paper's "
            "printed p values from its printed t and df."
        ),
    )
    parser.add_argument("data", type=Path, nargs="*", help="study database (SQLite) or CSV export, one per study")
    parser.add_argument("--out", type=Path, default=None, help="output folder")
    parser.add_argument("--paper-check", action="store_true", help="check the paper's 24 printed p values")
    parser.add_argument("--exclusions-from", type=Path, default=None, metavar="PROTOCOL",
                        help="take the [exclusions] rules from this protocol file (a CSV holds none; "
                             "for a database it replaces the protocol the database holds)")
    parser.set_defaults(handler=run_analyze)


def analyze_study(data, out: Path):
    """Tables, figures, models and RT summary of one study, written to ``out``; the report's part."""
    from analysis.figures import (
        mean_response_times,
        paper_figure,
        pooled_figure,
        rating_figure,
        speed_accuracy_figure,
    )
    from analysis.models import across_caption, across_datasets_frame, format_across, format_models, model_frame
    from analysis.report import StudyResult
    from analysis.tables import (
        beyond_layout,
        comparison_frame,
        mark_stand_ins,
        paper_layout,
        specs_for,
        table_notes,
        to_markdown,
        write_table,
    )
    from thaumatrope.output import file_in, write_atomically

    specs = specs_for(data)
    if not specs:
        raise InputError(f"{data.source}: no paper table compares {' and '.join(data.conditions)}")
    result = StudyResult(data, [], [], mean_response_times(data))
    for spec in specs:
        comparison = comparison_frame(data, spec)
        write_table(comparison, spec, out, data.stand_in_datasets)
        result.tables.append((spec, paper_layout(comparison, spec), beyond_layout(comparison, spec)))
        result.left_out[spec.name] = comparison["left_out"].iloc[0] if len(comparison) else ""
        models = model_frame(data, spec).assign(data_origin=data.origin)
        formatted = format_models(models, spec)
        write_atomically(out / f"{spec.name}_models.csv", models.to_csv(index=False))
        write_atomically(
            out / f"{spec.name}_models.md",
            f"{spec.caption} Paired test and models beside Student's t."
            f"\n\n{table_notes(comparison)}\n\n" + to_markdown(mark_stand_ins(formatted, data.stand_in_datasets)),
        )
        result.models.append((spec, models, formatted))
        across = across_datasets_frame(data, spec).assign(data_origin=data.origin)
        across_text, caption = format_across(across, data.stand_in_datasets), across_caption(across, spec)
        write_atomically(out / f"{spec.name}_across.csv", across.to_csv(index=False))
        write_atomically(out / f"{spec.name}_across.md", f"{spec.caption} One model across datasets. {caption}"
                         f"\n\n{table_notes(comparison)}\n\n" + to_markdown(across_text))
        result.across.append((spec, across, across_text, caption))
        result.figures.append(paper_figure(data, spec, out)[0].name)
        result.figures.append(pooled_figure(data, spec, out)[0].name)
    result.figures.append(rating_figure(data, out)[0].name)
    result.figures.append(speed_accuracy_figure(data, out)[0].name)
    write_atomically(file_in(out, f"response_times_{data.study}.csv"),
                     result.response_times.assign(data_origin=data.origin).to_csv())
    if data.presentation is not None:
        write_atomically(file_in(out, f"presentation_{data.study}.csv"),
                         data.presentation.assign(data_origin=data.origin).to_csv(index=False))
    return result


def refuse_inputs_in(out: Path, inputs: list[Path]) -> None:
    """Refuse a CSV input that lies in the output folder, where the tables are written (a
    Table 2 read from ``an/table2.csv`` would be replaced by ``--out an``). A database there is
    no risk: the writer never replaces an SQLite file."""
    from thaumatrope.output import is_sqlite_file

    try:
        folder = out.resolve()
    except (OSError, RuntimeError):
        return
    for path in inputs:
        try:
            inside = path.resolve().parent == folder
        except (OSError, RuntimeError, ValueError):
            continue
        if inside and path.is_file() and not is_sqlite_file(path):
            raise InputError(
                f"{path}: lies in the output folder {out}, where analyze writes its tables; give another --out"
            )


def exclusions_text(path: Path) -> str:
    """The text of a protocol file whose ``[exclusions]`` table ``--exclusions-from`` takes: only that
    table is read and checked (a file holding only ``[exclusions]`` will do; the scenes are not opened)."""
    from analysis.presentation import exclusion_rules

    try:
        text = path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as error:
        why = getattr(error, "strerror", None) or error
        raise InputError(f"--exclusions-from {path}: cannot read ({why})") from None
    try:
        exclusion_rules(text, f"--exclusions-from {path}")
    except InputError as error:
        raise InputError(str(error).replace("the protocol it holds is not TOML", "not TOML")) from None
    return text


def run_analyze(args) -> int:
    """Check the paper, or analyse the data and write the report."""
    from analysis.paper import format_check, paper_check

    if args.paper_check:
        checks = paper_check()
        for line in format_check(checks):
            print(line)
        if not args.data:
            return 0 if all(c.verdict != "not explained" for c in checks) else 1
    if not args.data:
        raise InputError("analyze: give one or more study databases or CSV exports (or --paper-check)")
    if args.out is None:
        raise InputError("analyze: give --out DIR")
    from analysis.data import load_trials
    from analysis.report import write_report
    from thaumatrope.output import ensure_folder
    from thaumatrope.version import package_version

    rules_text = None
    if args.exclusions_from is not None:
        rules_text = exclusions_text(args.exclusions_from)
    refuse_inputs_in(args.out, args.data)
    studies = [load_trials(path, rules_text) for path in args.data]
    seen: dict[frozenset, Path] = {}
    for data in studies:
        pair = frozenset(data.conditions)
        if pair in seen:
            raise InputError(f"{data.source} and {seen[pair]} compare the same conditions; analyse them separately")
        seen[pair] = data.source
    ensure_folder(args.out, "output")
    results = []
    for data in studies:
        for bad in data.bad_rows:
            print(f"thaumatrope: {data.source}: left out {bad}")
        for warning in data.warnings:
            print(f"thaumatrope: {data.source}: warning: {warning}")
        result = analyze_study(data, args.out)
        results.append(result)
        names = ", ".join(spec.name for spec, _, _ in result.tables)
        note = " (SIMULATED participants)" if data.simulated else ""
        print(
            f"{data.label}: {len(data.frame)} trials, "
            f"{data.frame['participant_id'].nunique()} participants{note}: {names}"
        )
    report = write_report(results, args.out / "report.html", package_version())
    print(f"report: {report}")
    return 0


def register_power(commands) -> None:
    """``thaumatrope power PROTOCOL [--simulate M] [--participants N ...] [--search LOW HIGH] [--simulations K]``."""
    parser = commands.add_parser(
        "power",
        help="participants needed: analytic (statsmodels) and by simulating whole studies with an observer model",
        description=(
            "Analytic participants for a Cohen's d and/or two correct rates, and the rejection rate of each table's "
            "test per dataset over simulated studies of PROTOCOL with the observer model. With --simulate null the "
            "rate is the type-I error rate. --search finds, per table and dataset, the smallest participant count "
            "whose simulated power reaches --power."
        ),
    )
    parser.add_argument("protocol", type=Path, help="protocol file (TOML)")
    parser.add_argument("--simulate", default="paper", metavar="MODEL", help="observer model: paper, null or a file")
    parser.add_argument("--participants", type=int, nargs="+", default=None, metavar="N",
                        help="participant counts to simulate (default: the protocol's, unless --search is given)")
    parser.add_argument("--search", type=int, nargs=2, default=None, metavar=("LOW", "HIGH"),
                        help="bisect LOW..HIGH participants for the smallest count with simulated power >= --power")
    parser.add_argument("--simulations", type=int, default=1000, metavar="K",
                        help="simulated studies per count (with --search: drawn once, at HIGH)")
    parser.add_argument("--alpha", type=float, default=0.05)
    parser.add_argument("--power", type=float, default=0.8, help="target power (analytic and --search)")
    parser.add_argument("--cohen-d", type=float, default=None, help="rating effect for the analytic answer")
    parser.add_argument("--rates", type=float, nargs=2, default=None, metavar=("THAUMATROPE", "OTHER"),
                        help="correct rates for the analytic answer")
    parser.add_argument("--seed", type=seed, default=0, help="seed of the simulated studies (0 or more)")
    parser.add_argument("--variance", nargs="+", default=[], metavar="NAME=SD",
                        help="participant and scene SDs of the simulated observers, over the protocol's [variance] "
                             "(participant_sd_logit, scene_sd_logit, participant_sd_rating, scene_sd_rating)")
    parser.add_argument("--from-pilot", type=Path, default=None, metavar="DATA",
                        help="take the SDs from the mixed models of a pilot study (database or CSV export)")
    parser.add_argument("--test", choices=("paper", "model"), default="paper",
                        help="the test whose power is simulated: the paper's t test per dataset, or the condition "
                             "effect per dataset in the mixed model across datasets, fitted to every simulated "
                             "study (slow: use --simulations 100 to 200; not with --search or --sensitivity)")
    parser.add_argument("--sensitivity", action="store_true",
                        help="per table and dataset, the smallest effect with simulated power >= --power at each "
                             "--participants count")
    parser.set_defaults(handler=run_power)


def run_power(args) -> int:
    """Print the analytic answers, the simulated rejection rates and the searched participant counts."""
    from analysis.power import (
        analytic_participants,
        describe_variance,
        model_rejection_rates,
        parse_variance,
        search_participants,
        sensitivity,
        simulate_power,
        simulate_studies,
        table_for,
        variance_from_pilot,
    )
    from analysis.tables import TABLES
    from study.design.protocol import load_protocol
    from study.observers.simulate import load_model

    if not 0 < args.alpha < 1 or not 0 < args.power < 1:
        raise InputError("--alpha and --power must lie strictly between 0 and 1")
    if args.simulations < 1 or (args.participants and min(args.participants) < 2):
        raise InputError("--simulations must be at least 1 and --participants at least 2")
    if args.test == "model" and (args.search or args.sensitivity):
        raise InputError("--test model: only with --participants (every simulated study is fitted; a search or "
                         "sensitivity would fit thousands)")
    if args.search and not 2 <= args.search[0] <= args.search[1]:
        raise InputError(f"--search {args.search[0]} {args.search[1]}: needs 2 <= LOW <= HIGH")
    if args.rates is not None and not all(0 <= r <= 1 for r in args.rates):  # NaN fails too
        raise InputError(f"--rates {args.rates[0]} {args.rates[1]}: must be probabilities (0 to 1)")
    protocol = load_protocol(args.protocol)
    model = load_model(args.simulate)
    model.check_covers(protocol)
    variance = protocol.variance
    if args.from_pilot is not None:
        from analysis.data import load_trials

        variance, lines = variance_from_pilot(load_trials(args.from_pilot))
        print("\n".join(lines))
    protocol = dataclasses.replace(protocol, variance=parse_variance(args.variance, variance))
    if not any(spec.conditions == frozenset(protocol.conditions) for spec in TABLES):
        raise InputError(f"{args.protocol}: no table of the paper compares {' and '.join(sorted(protocol.conditions))} "
                         "(Tables 2-3: traditional vs thaumatrope; 4-5: static vs thaumatrope)")

    def analytic(flag: str, spec, **effect) -> int:
        """The analytic answer; an effect it cannot solve for is bad input naming ``flag``."""
        try:
            return analytic_participants(args.power, args.alpha, spec.alternative, **effect)
        except ValueError as error:
            raise InputError(f"{flag}: {error}") from None

    if args.cohen_d is not None:
        spec = table_for(protocol, "rating")
        n = analytic(f"--cohen-d {args.cohen_d}", spec, cohen_d=args.cohen_d)
        print(
            f"analytic ({spec.name}, {spec.alternative}): "
            f"d = {args.cohen_d} needs {n} participants for power {args.power}"
        )
    if args.rates is not None:
        spec = table_for(protocol, "correct")
        n = analytic(f"--rates {args.rates[0]} {args.rates[1]}", spec, rates=tuple(args.rates))
        print(
            f"analytic ({spec.name}, {spec.alternative}): "
            f"rates {args.rates[0]} vs {args.rates[1]} need {n} participants for power {args.power}"
        )
    print(
        f"simulated with observer model {model.name}: "
        f"{args.simulations} studies per participant count, alpha {args.alpha}; {describe_variance(protocol.variance)}"
    )
    if args.sensitivity:
        for participants in args.participants or [protocol.participants]:
            print_sensitivity(sensitivity(protocol, model, participants, args.power, args.simulations, args.alpha,
                                          args.seed))
        return 0
    if args.search:
        print_search(search_participants(protocol, model, args.power, *args.search, args.simulations, args.alpha,
                                         args.seed), args.seed)
        if not args.participants:
            return 0
    if args.test == "model":
        print("test: the condition effect per dataset in the mixed model across datasets, fitted to every study")
    print("table   dataset  participants  rejection rate  95% interval")
    for participants in args.participants or [protocol.participants]:
        if args.test == "model":
            rates = model_rejection_rates(protocol, simulate_studies(protocol, model, participants, args.simulations,
                                                                     args.seed), args.alpha)
        else:
            rates = simulate_power(protocol, model, participants, args.simulations, args.alpha, args.seed)
        for r in rates.itertuples():
            print(
                f"{r.table}  {r.dataset:<7}  {r.participants:>12}  {r.rejection_rate:>14.3f}  [{r.CI95_low:.3f}, "
                f"{r.CI95_high:.3f}]"
            )
        if model.name == "null":
            for line in type_one_lines(rates, args.alpha):
                print(line)
    return 0


def type_one_lines(rates, alpha: float) -> list[str]:
    """Per table (one measure and contrast each: Tables 4 and 5 are not pooled), the type-I error
    rate over its datasets' null tests, with its Clopper-Pearson interval; where the nominal alpha
    lies outside the interval of a 0/1 measure, why that is expected."""
    from statsmodels.stats.proportion import proportion_confint

    from analysis.tables import TABLES

    measures = {spec.name: spec.measure for spec in TABLES}
    lines = []
    for table, rows in rates.groupby("table", sort=True):
        rejected = int(round((rows["rejection_rate"] * rows["simulations"]).sum()))
        total = int(rows["simulations"].sum())
        low, high = proportion_confint(rejected, total, alpha=0.05, method="beta")
        line = (f"type-I error rate of {table} over its {total} null tests: {rejected / total:.4f} [{low:.4f}, "
                f"{high:.4f}]: the nominal {alpha} is {'inside' if low <= alpha <= high else 'OUTSIDE'} the interval")
        if not low <= alpha <= high and measures.get(table) == "correct":
            line += (" (expected of a t test on 0/1 values: the correct counts, and so t, take few values, so the "
                     "test is discrete and its exact size at this n and rate differs from the nominal alpha; the "
                     "interval estimates that exact size)")
        lines.append(line)
    return lines


def print_sensitivity(found) -> None:
    """The smallest detectable effects at one participant count, one line per table and dataset."""
    first = found.iloc[0]
    print(f"sensitivity: the smallest effect with power >= {first.target} at {first.participants} participants "
          "(log odds of x against y for an average participant and scene; correct rate or mean rating beside)")
    print("table   dataset  effect (log odds)  power  95% interval     condition: y -> x")
    for r in found.itertuples():
        values = (f"{r.y_value:.3f} -> {r.x_at_effect:.3f}" if r.measure == "correct"
                  else f"{r.y_value:.2f} -> {r.x_at_effect:.2f} (mean)")
        interval = f"{r.power:.3f}  [{r.CI95_low:.3f}, {r.CI95_high:.3f}]"
        if r.reached:
            print(f"{r.table}  {r.dataset:<7}  {r.effect_logit:>17.2f}  {interval}  {r.x}: {values}")
        else:
            print(f"{r.table}  {r.dataset:<7}  not reached by {r.effect_logit:g}: power {interval}")


def print_search(found, seed: int) -> None:
    """The searched participant counts, one line per table and dataset."""
    first = found.iloc[0]
    print(f"search: bisection over {first.search_low}..{first.search_high} participants for power >= {first.target} "
          f"(studies drawn once with {first.search_high} participants, seed {seed}; a smaller count uses their first "
          "participants; power taken as non-decreasing in the count)")
    print("table   dataset  participants  power  95% interval")
    for r in found.itertuples():
        interval = f"{r.power:.3f}  [{r.CI95_low:.3f}, {r.CI95_high:.3f}]"
        if r.reached:
            print(f"{r.table}  {r.dataset:<7}  {r.participants:>12}  {interval}")
        else:
            print(f"{r.table}  {r.dataset:<7}  not reached by {r.participants} (range exhausted): power {interval}")


def register_check(commands) -> None:
    """``thaumatrope check FILE [FILE ...] [--schema NAME]``."""
    parser = commands.add_parser(
        "check",
        help="validate files the platform wrote (exports, tables, databases, JSON) against their schemas",
        description="Validate each FILE against its JSON Schema in data_schema/, inferred from the file's name "
                    "or given with --schema.",
    )
    parser.add_argument("files", type=Path, nargs="+", metavar="FILE")
    parser.add_argument("--schema", default=None, metavar="NAME", help="schema name (data_schema/NAME.schema.json)")
    parser.set_defaults(handler=run_check)


def run_check(args) -> int:
    """Check every file; stop at the first invalid one (one error line, exit 2)."""
    from analysis.check import check_file

    for path in args.files:
        print(check_file(path, args.schema))
    return 0
