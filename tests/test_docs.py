"""The repository documents itself: every document a docstring or comment cites exists in the
repository, and so does every section it cites by its title; nothing cites a document that is
not in it (the project brief is not part of the product)."""

from __future__ import annotations

import re

from conftest import REPO, SRC

CITE = re.compile(r"((?:docs|tests|sitl|configs)/[\w./-]+\.(?:md|py|yaml))(?:,\s*\"([^\"]+)\")?")


def _sources():
    return sorted(SRC.rglob("*.py"))


def _headings(path) -> list[str]:
    return [ln.lstrip("#").strip() for ln in path.read_text().splitlines() if ln.startswith("#")]


def test_every_cited_document_and_section_exists():
    missing = []
    for path in _sources():
        text = path.read_text()
        for m in CITE.finditer(text.replace("\n", " ")):
            target = REPO / m.group(1)
            if not target.exists():
                missing.append(f"{path.relative_to(REPO)}: {m.group(1)}")
            elif m.group(2) and target.suffix == ".md":
                title = " ".join(m.group(2).split())
                if not any(h.startswith(title) for h in _headings(target)):
                    missing.append(f"{path.relative_to(REPO)}: {m.group(1)}, \"{title}\"")
    assert not missing, missing


def test_nothing_cites_the_brief():
    for path in _sources() + [REPO / "README.md", REPO / "sitl" / "README.md",
                              *sorted((REPO / "docs").glob("*.md")),
                              *sorted((REPO / "tests").glob("*.py")),
                              *sorted((REPO / "configs").rglob("*.yaml"))]:
        if path.name == "test_docs.py":
            continue
        assert "DESIGN" not in path.read_text(), path


def test_the_architecture_says_where_each_equation_lives():
    text = (REPO / "docs" / "architecture.md").read_text()
    table = text[text.index("## Where each equation lives"):]
    rows = [ln for ln in table.splitlines() if re.match(r"\| \d", ln)]
    cited = set()
    for row in rows:
        for part in row.split("|")[1].split(","):
            lo, _, hi = part.strip().partition("-")
            cited.update(range(int(lo), int(hi or lo) + 1))
    assert set(range(1, 52)) - cited <= {35, 36, 45, 46, 47, 48, 49}, sorted(set(range(1, 52)) - cited)
    for mod in re.findall(r"`((?:model|vehicle|afttcs)/\w+\.py)", table):
        assert (SRC / mod).exists(), mod


def test_every_key_of_a_scenario_and_a_campaign_file_is_in_the_reference():
    """docs/configs.md lists every key the loaders accept (a new field without its row fails)."""
    import dataclasses

    from qafttc_mav.campaign.spec import Axes, CampaignFile
    from qafttc_mav.scenario import Reference, ReferenceStep, Scenario
    from qafttc_mav.uncertainty import Uncertainty
    text = (REPO / "docs" / "configs.md").read_text()
    rows = set(re.findall(r"^\| `([\w.]+)` \|", text, re.M))
    want = set()
    for cls, prefix in ((Scenario, ""), (Uncertainty, "uncertainty."), (Reference, "reference."),
                        (CampaignFile, ""), (Axes, "axes.")):
        for f in dataclasses.fields(cls):
            if f.name not in ("reference", "uncertainty", "axes"):
                want.add(prefix + f.name)
    steps = {f.name for f in dataclasses.fields(ReferenceStep)}
    assert all(f"`{k}`" in text or k in ("x", "y", "z", "psi") for k in steps)
    assert want <= rows, sorted(want - rows)
