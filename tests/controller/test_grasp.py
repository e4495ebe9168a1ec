# Loading and validating grasps; W built from contacts against the paper's W.
import copy
import json

import numpy as np
import pytest

from controller.cli import refuse_unknown_keys
from controller.optim import GraspFormatError, build_grasp_matrix, grasp_from_dict, load_grasp
from tests.conftest import GRASP_FILES, SHARED_GRASPS, own_copy


def test_grasp_matrix_from_contacts_reproduces_the_paper_exactly(paper, paper_data):
    assert np.array_equal(build_grasp_matrix(paper.contacts), np.array(paper_data["grasp_matrix"]))


def test_paper_start_point_balances_the_printed_wrench(paper):
    # notes: the printed example satisfies W c = [1, 1, -1, 0, 0.5, 0.5] = -external_wrench
    residual = paper.grasp_matrix @ paper.initial_forces + paper.external_wrench
    assert np.max(np.abs(residual)) < 1e-4
    assert np.allclose(-paper.external_wrench, [1, 1, -1, 0, 0.5, 0.5])


def test_scalar_weights_become_blocks(paper):
    assert paper.wp.shape == (4, 3, 3) and np.allclose(paper.wp, np.eye(3))
    assert np.allclose(paper.wi, 0.512 * np.eye(3))


@pytest.mark.skipif(not SHARED_GRASPS.is_dir(), reason=f"no {SHARED_GRASPS}: nothing to agree with")
def test_the_repository_s_grasp_files_agree_with_shared_s():
    """Where the team's shared/grasps is beside the clone, each of its files the
    repository has a copy of (the paper example, the stress cases) says the same."""
    copies = {path: own_copy(path) for path in SHARED_GRASPS.rglob("*.json")}
    assert any(copies.values())
    for path, copy in copies.items():
        assert copy is None or json.loads(copy.read_text()) == json.loads(path.read_text()), (copy, path)


def test_explicit_grasp_matrix_without_contacts(paper_data):
    data = {key: value for key, value in paper_data.items() if key != "contacts"}
    data["mu"] = 0.4
    problem = grasp_from_dict(data)
    assert problem.n_contacts == 4 and np.allclose(problem.mu, 0.4)


def test_weight_blocks_per_contact(paper_data):
    data = copy.deepcopy(paper_data)
    data["weights"]["Wi"] = [(np.eye(3) * (k + 1)).tolist() for k in range(4)]
    problem = grasp_from_dict(data)
    assert np.allclose(problem.wi[2], 3 * np.eye(3))


def _broken(paper_data, change):
    data = copy.deepcopy(paper_data)
    change(data)
    return data


BAD_INPUTS = {
    "mu negative": (lambda d: d["contacts"][2].update(mu=-0.2), "contacts[2].mu"),
    "mu zero": (lambda d: d["contacts"][0].update(mu=0), "contacts[0].mu"),
    "frame not orthonormal": (lambda d: d["contacts"][1].update(tangent1=[1.0, 0.1, 0.0]), "contacts[1]"),
    "normal not unit": (lambda d: d["contacts"][3].update(normal=[0.0, -2.0, 0.0]), "contacts[3]"),
    "position wrong length": (lambda d: d["contacts"][1].update(position=[0.0, 1.0]), "contacts[1].position"),
    "nan in position": (lambda d: d["contacts"][0].update(position=[float("nan"), 0, 0]), "contacts[0].position"),
    "string in normal": (lambda d: d["contacts"][0].update(normal=["x", 0, 0]), "contacts[0].normal"),
    "missing tangent": (lambda d: d["contacts"][2].pop("tangent2"), "contacts[2].tangent2"),
    "wrench wrong length": (lambda d: d.update(external_wrench=[1, 2, 3]), "external_wrench"),
    "wrench infinite": (lambda d: d.update(external_wrench=[float("inf")] + [0] * 5), "external_wrench"),
    "wrench missing": (lambda d: d.pop("external_wrench"), "external_wrench"),
    "weight negative": (lambda d: d["weights"].update(Wp=-1), "weights.Wp"),
    "weight block not pd": (lambda d: d["weights"].update(Wi=[np.diag([1, 1, -1]).tolist()] * 4), "weights.Wi[0]"),
    "weight block not symmetric": (lambda d: d["weights"].update(Wi=[[[1, 0.5, 0], [0, 1, 0], [0, 0, 1]]] * 4),
                                   "weights.Wi[0]"),
    "weight blocks wrong count": (lambda d: d["weights"].update(Wp=[np.eye(3).tolist()] * 3), "weights.Wp"),
    "initial forces wrong length": (lambda d: d.update(initial_forces=[1.0] * 11), "initial_forces"),
    "grasp matrix disagrees": (lambda d: d["grasp_matrix"][0].__setitem__(0, 0.5), "grasp_matrix"),
    "no geometry": (lambda d: (d.pop("contacts"), d.pop("grasp_matrix")), "grasp"),
    "matrix without mu": (lambda d: d.pop("contacts"), "mu"),
}


@pytest.mark.parametrize("case", sorted(BAD_INPUTS))
def test_bad_input_is_a_clear_error_naming_the_field(paper_data, case):
    change, field = BAD_INPUTS[case]
    with pytest.raises(GraspFormatError) as error:
        grasp_from_dict(_broken(paper_data, change))
    assert str(error.value).startswith(field), str(error.value)


def test_unreadable_and_non_json_files(tmp_path):
    with pytest.raises(GraspFormatError, match="cannot read"):
        load_grasp(tmp_path / "missing.json")
    bad = tmp_path / "bad.json"
    bad.write_text("{not json")
    with pytest.raises(GraspFormatError, match="not valid JSON"):
        load_grasp(bad)
    bad.write_text("[1, 2]")
    with pytest.raises(GraspFormatError, match="JSON object"):
        load_grasp(bad)


GRASP_TYPOS = {
    "top level": (lambda d: d.update(initial_force=d.pop("initial_forces")),
                  "initial_force: unknown key (did you mean 'initial_forces'?)"),
    "contact": (lambda d: d["contacts"][1].update(nromal=d["contacts"][1].pop("normal")),
                "contacts[1].nromal: unknown key (did you mean 'normal'?)"),
    "weights": (lambda d: d["weights"].update(wp=d["weights"].pop("Wp")),
                "weights.wp: unknown key (known keys: Wi, Wp)"),
}


@pytest.mark.parametrize("case", sorted(GRASP_TYPOS))
def test_solve_s_loader_refuses_a_typo_naming_the_file_its_path_and_the_closest_key(paper_data, tmp_path, case):
    change, message = GRASP_TYPOS[case]
    path = tmp_path / "grasp.json"
    path.write_text(json.dumps(_broken(paper_data, change)))
    with pytest.raises(GraspFormatError) as error:
        load_grasp(path, check=refuse_unknown_keys)
    assert str(error.value) == f"{path}: {message}"


@pytest.mark.parametrize("path", GRASP_FILES)
def test_every_grasp_file_has_only_known_keys(path):
    assert load_grasp(path, check=refuse_unknown_keys).n_contacts >= 1
