"""Table I counting (000 §IV-B): outcome rows that reproduce the paper's numbers give exactly its table."""

import pytest

from atgjax.studies.ratchet_settings import PAPER_COMPLETE, PAPER_TABLE_I
from atgjax.studies.ratchet_table import check_outcomes, table_i, table_i_markdown


def _row(attempts=1, mate=True, tighten=True, back=True):
    return {"a_attempts": attempts, "a_attempted": attempts > 0, "a_success": True,
            "b_attempted": True, "b_success": mate, "c_attempted": mate, "c_success": mate and tighten,
            "d_attempted": True, "d_success": True, "e_attempted": True, "e_success": back}


def _paper_like_rows():
    # 22 settings: 2 needed a second grasp, 3 failed mating (so 19 tightenings), 1 tightening failed (the socket
    # slipped), 4 of the fully tightened settings failed putting the ratchet back: complete = 18 - 4 = 14.
    rows = [_row() for _ in range(22)]
    rows[0]["a_attempts"] = rows[1]["a_attempts"] = 2
    for i in (2, 3, 4):
        rows[i] = _row(mate=False)
    rows[5] = _row(tighten=False)
    for i in (6, 7, 8, 9):
        rows[i]["e_success"] = False
    return rows


def test_paper_like_outcomes_give_the_papers_table():
    t = table_i(_paper_like_rows())
    assert {s: t[s] for s in "abcde"} == PAPER_TABLE_I
    assert t["complete"] == PAPER_COMPLETE and t["complete_settings"] == (14, 22)
    md = table_i_markdown(t)
    assert "| paper (Robonaut-2) | 22 / 24 (92 %)" in md and md.count("14 / 24") == 2


def test_execution_rules_are_checked():
    bad = _row(mate=False)
    bad["c_attempted"] = True  # tightening attempted after a failed mating
    with pytest.raises(ValueError, match="tightening attempted"):
        check_outcomes([bad])
    bad = _row()
    bad.update(a_success=False)  # mating attempted without a grasped ratchet
    with pytest.raises(ValueError, match="subtask b attempted"):
        check_outcomes([bad])
    bad = _row()
    bad.update(e_attempted=False)
    with pytest.raises(ValueError, match="subtask e succeeded without"):
        check_outcomes([bad])
    with pytest.raises(ValueError, match="missing 'a_attempts'"):
        check_outcomes([{"a_success": True}])
    with pytest.raises(ValueError, match="a_attempts"):
        check_outcomes([_row(attempts=-1)])
