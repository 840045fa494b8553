"""The $1 protocols of bench/recognition_user.py (`bench/recognition.py --as-user --protocols dollar-...`):
which takes train and which are the queries, as `cernet data import` selects them; no training."""

import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "bench"))
import recognition_user as ru  # noqa: E402

from cernet_cli.data.dollar import import_dollar  # noqa: E402

GESTURES = [f"g{i:02d}" for i in range(16)]


def records(people=ru.PEOPLE):
    """The study's layout: 10 people x 3 speeds x 16 gestures x 10 takes (4,800 records)."""
    return [
        {"subject": p, "speed": sp, "take": k, "label": g}
        for p in people
        for sp in ("slow", "medium", "fast")
        for g in GESTURES
        for k in range(1, 11)
    ]


def split(name, recs):
    train_sel, query_sel = ru.dollar_selections(*ru.parse_dollar(name))
    return ru.selected(recs, train_sel), ru.selected(recs, query_sel)


@pytest.mark.parametrize(
    "name, n_train, n_query",
    [
        ("dollar-person:k=1:s05", 16, 320),
        ("dollar-person:k=3:s02", 48, 320),
        ("dollar-person:k=5:s11", 80, 320),
        ("dollar-sitting:s05", 96, 160),
        ("dollar-across:s05", 432, 480),
        ("dollar-stranger:k=1:s05", 16, 4320),
        ("dollar-stranger:k=3:s07", 48, 4320),
    ],
)
def test_each_protocol_trains_and_queries_the_takes_it_says(name, n_train, n_query):
    recs = records()
    tr, q = split(name, recs)
    assert (len(tr), len(q)) == (n_train, n_query)
    assert not set(tr) & set(q)  # no query was trained on
    for idx in (tr, q):  # every gesture in both, equally often
        counts = {g: sum(recs[i]["label"] == g for i in idx) for g in GESTURES}
        assert set(counts.values()) == {len(idx) // 16}


def test_who_and_which_speeds_train_and_query():
    recs = records()
    tr, q = split("dollar-person:k=3:s02", recs)
    assert {recs[i]["subject"] for i in tr + q} == {"s02"}
    assert {(recs[i]["speed"], recs[i]["take"]) for i in tr} == {("medium", k) for k in (1, 2, 3)}
    assert {recs[i]["speed"] for i in q} == {"slow", "fast"} and len({recs[i]["take"] for i in q}) == 10

    tr, q = split("dollar-sitting:s05", recs)
    assert {(recs[i]["speed"], recs[i]["take"]) for i in tr} == {(s, k) for s in ("medium", "slow") for k in (1, 2, 3)}
    assert {recs[i]["speed"] for i in q} == {"fast"} and {recs[i]["subject"] for i in tr + q} == {"s05"}

    tr, q = split("dollar-across:s05", recs)
    assert {recs[i]["subject"] for i in tr} == set(ru.PEOPLE) - {"s05"}
    assert {recs[i]["subject"] for i in q} == {"s05"} and {recs[i]["speed"] for i in q} == {"slow", "medium", "fast"}

    tr, q = split("dollar-stranger:k=1:s05", recs)
    assert {(recs[i]["subject"], recs[i]["speed"], recs[i]["take"]) for i in tr} == {("s05", "medium", 1)}
    assert {recs[i]["subject"] for i in q} == set(ru.PEOPLE) - {"s05"}


@pytest.mark.parametrize(
    "name",
    [
        "dollar-person:s05",
        "dollar-person:k=2:s05",
        "dollar-sitting:k=3:s05",
        "dollar-stranger:k=5:s05",
        "dollar-x:s05",
        "dollar-across:s01",
    ],
)
def test_a_protocol_name_that_is_none_of_them_is_refused_with_one_line(name):
    with pytest.raises(SystemExit, match="give dollar-person:k=1|3|5:sNN"):
        ru.parse_dollar(name)


def _xml(name, subject, speed, number, dx):
    pts = "".join(f'<Point X="{x + dx}" Y="{y}" T="{t}" />' for x, y, t in ((10, 20, 1000), (60, 30, 1016), (110, 90, 1040)))
    return (
        f'<Gesture Name="{name}" Subject="{subject}" Speed="{speed}" Number="{number}" NumPts="3" '
        f'Date="Friday, March 09, 2007" TimeOfDay="9:53:43 PM">{pts}</Gesture>'
    )


def test_the_selection_is_what_cernet_data_import_imports(tmp_path):
    """`selected` on every take's record picks exactly the takes that `cernet data import`'s
    --subject/--speed/--takes of the same selection import (the bench checks each set it imports)."""
    people = ("s02", "s03", "s04")
    for p in people:
        for sp in ("slow", "medium", "fast"):
            for g in ("arrow", "v"):
                for k in range(1, 6):
                    f = tmp_path / p / sp / f"{g}{k:02d}.xml"
                    f.parent.mkdir(parents=True, exist_ok=True)
                    f.write_text(_xml(f"{g}{k:02d}", p[1:], sp, k, k))
    every = import_dollar(tmp_path).takes
    key = ("subject", "speed", "take", "file")
    for kind, k in (("person", 3), ("sitting", None), ("across", None), ("stranger", 1)):
        for sel in ru.dollar_selections(kind, k, "s03", people):
            got = import_dollar(tmp_path, subjects=sel.get("subject"), speeds=sel.get("speed"), takes=sel.get("takes")).takes
            assert [tuple(r[c] for c in key) for r in got] == [tuple(every[i][c] for c in key) for i in ru.selected(every, sel)]


def test_the_summary_is_the_mean_over_people_and_the_worst_person():
    def row(person, top1, dtw, ece):
        return {
            "person": person,
            "trials": 320,
            "train_s": 10.0,
            "infer_s": 2.0,
            "top1": top1,
            "top2": top1,
            "dtw_nn": dtw,
            "dtw_nn_top2": dtw,
            "ece": ece,
            "ece_floor": [0.01] * 4,
            "auroc": [0.9, 0.9, None, 0.8],
        }

    s = ru.people_summary(
        [row("s02", [0.8, 0.9, 1.0, 1.0], [0.7, 0.9, 1.0, 0.9], [0.1, 0.0, 0.0, 0.0]),
         row("s03", [0.6, 1.0, 1.0, 0.9], [0.7, 0.9, 0.9, 0.9], [0.0, 0.2, 0.0, 0.0])]
    )  # fmt: skip
    assert s["mean"]["top1"] == pytest.approx([0.7, 0.95, 1.0, 0.95])
    assert s["mean"]["queries"] == 640 and s["mean"]["auroc"][2] is None
    assert [p for _, p in s["worst"]["top1"]] == ["s03", "s02", "s02", "s03"]
    assert [v for v, _ in s["worst"]["top1_minus_dtw_nn"]] == pytest.approx([-0.1, 0.0, 0.0, 0.0])
    assert s["worst"]["ece"][1] == (0.2, "s03") and s["worst"]["auroc"][3] == (0.8, "s02")
