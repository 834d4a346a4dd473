"""``arm: {"urdf": "..."}``: the Section 4 arm written by hand as URDF plans as the
default arm does, and everything else is a 422 ``urdf_invalid`` naming the element."""

from __future__ import annotations

import random
import re
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
from fastapi.testclient import TestClient

import planner
from service.contract import ServiceError
from service.contract import requests as rq
from service.planning.problems import arm
from service.planning.urdf import arm_from_urdf, arm_spec_from_urdf
from tests.service.conftest import SECTION4, make_client

pytestmark = pytest.mark.filterwarnings("error")  # a NaN read would warn

_ROD = 'ixx="0" ixy="0" ixz="0" iyy="0" iyz="0"'

SECTION4_URDF = f"""<?xml version="1.0" encoding="UTF-8"?>
<robot name="section4">
  <link name="base"/>
  <link name="link1">
    <inertial><origin xyz="0.5 0 0"/><mass value="1"/>
      <inertia {_ROD} izz="0.08333333333333333"/></inertial>
  </link>
  <link name="link2">
    <inertial><origin xyz="0.5 0 0"/><mass value="1"/>
      <inertia {_ROD} izz="0.08333333333333333"/></inertial>
  </link>
  <link name="link3">
    <inertial><origin xyz="0.3 0 0"/><mass value="0.6"/>
      <inertia {_ROD} izz="0.0045"/></inertial>
  </link>
  <link name="tool"/>
  <joint name="joint1" type="continuous">
    <parent link="base"/><child link="link1"/>
    <origin xyz="0.2 0.6 0" rpy="0 0 0"/><axis xyz="0 0 1"/>
  </joint>
  <joint name="joint2" type="revolute">
    <parent link="link1"/><child link="link2"/>
    <origin xyz="1 0 0"/><axis xyz="0 0 1"/>
    <limit effort="50" lower="-3.14" upper="3.14" velocity="10"/>
  </joint>
  <joint name="joint3" type="continuous">
    <parent link="link2"/><child link="link3"/>
    <origin xyz="1 0 0"/><axis xyz="0 0 1"/>
    <limit effort="0" velocity="10"/>
  </joint>
  <joint name="tip" type="fixed">
    <parent link="link3"/><child link="tool"/><origin xyz="0.6 0 0"/>
  </joint>
</robot>
"""


def _request(urdf: str, **arm_fields: Any) -> dict[str, Any]:
    return SECTION4 | {"arm": {"urdf": urdf, **arm_fields}}


@pytest.fixture(scope="module")
def client(tmp_path_factory: pytest.TempPathFactory) -> Iterator[TestClient]:
    with make_client(tmp_path_factory.mktemp("urdf") / "store") as c:
        yield c


def test_the_section4_urdf_is_the_default_arm() -> None:
    assert arm_from_urdf(SECTION4_URDF) == planner.Arm()
    assert arm(rq.UrdfArmSpec(urdf=SECTION4_URDF)) == arm(rq.ArmSpec())


def test_the_section4_urdf_plans_exactly_like_the_default_arm(client: TestClient) -> None:
    default = client.post("/plan", json=SECTION4)
    urdf = client.post("/plan", json=_request(SECTION4_URDF))
    assert default.status_code == urdf.status_code == 200, urdf.text
    a, b = default.json(), urdf.json()
    assert a["id"] != b["id"]  # another request, another plan id
    assert b["arm"] == a["arm"]  # the echo is the arm read from the URDF
    # every number the same, bit for bit, once the plan ids are set aside
    assert urdf.text.replace(b["id"], a["id"]) == default.text
    # and the stored plan serves its log and figure again from the URDF
    assert client.get(f"/plans/{b['id']}").json() == b
    assert client.get(f"/plans/{b['id']}/figure.svg").status_code == 200


def test_dynamics_inertial_rotation_offsets_and_gravity_are_read() -> None:
    text = (
        SECTION4_URDF.replace(
            '<limit effort="50"', '<dynamics damping="0.25" friction="0.5"/><limit effort="50"'
        )
        # link 3's inertial rotated by pi/2 about x: its izz is the tensor's iyy
        .replace(
            '<origin xyz="0.3 0 0"/><mass value="0.6"/>\n      <inertia ixx="0" ixy="0" '
            'ixz="0" iyy="0" iyz="0" izz="0.0045"/>',
            '<origin xyz="0.3 0 0.1" rpy="1.5707963267948966 0 0"/><mass value="0.6"/>'
            '<inertia ixx="0.001" ixy="0" ixz="0" iyy="0.007" iyz="0" izz="0.002"/>',
        )
        .replace(
            '<origin xyz="1 0 0"/><axis xyz="0 0 1"/>\n    <limit effort="0"',
            '<origin xyz="1.25 0 0.05"/><axis xyz="0 0 1"/>\n    <limit effort="0"',
        )
    )
    spec = arm_spec_from_urdf(text, gravity=(0.0, -1.5))
    links = spec.links
    assert (links[1].damping, links[1].friction) == (0.25, 0.5)
    assert (links[0].damping, links[2].friction) == (0.0, 0.0)
    assert links[1].length == 1.25  # joint 3 at (1.25, 0, 0.05): the in-plane distance
    assert links[2].com == 0.3
    assert links[2].inertia == pytest.approx(0.007, abs=1e-15)
    assert spec.gravity == [0.0, -1.5]


def test_gravity_beside_the_urdf_reaches_the_plan(client: TestClient) -> None:
    response = client.post(
        "/plan", json=_request(SECTION4_URDF, gravity=[0.0, -1.0]) | {"duration": 2.0}
    )
    assert response.status_code == 200, response.text
    assert response.json()["arm"]["gravity"] == [0.0, -1.0]


def _sub(old: str, new: str, count: int = 1) -> str:
    assert old in SECTION4_URDF, old
    return SECTION4_URDF.replace(old, new, count)


_JOINT3 = '<joint name="joint3" type="continuous">'
_BILLION_LAUGHS = (
    '<?xml version="1.0"?><!DOCTYPE robot [<!ENTITY a "aaaaaaaaaa">'
    '<!ENTITY b "&a;&a;&a;&a;&a;&a;&a;&a;&a;&a;">]><robot name="&b;"/>'
)
_EXTERNAL = (
    '<?xml version="1.0"?><!DOCTYPE robot [<!ENTITY x SYSTEM "file:///etc/passwd">]>'
    '<robot name="&x;"/>'
)

REFUSALS: dict[str, tuple[str, str]] = {
    # name: (URDF, a pattern the detail must contain)
    "not_xml": ("<robot name='a'><link", "not well-formed XML"),
    "dtd_entities": (_BILLION_LAUGHS, "no DTD or entity"),
    "external_entity": (_EXTERNAL, "no DTD or entity"),
    "bad_number": (_sub('<mass value="0.6"/>', '<mass value="heavy"/>'), "not a URDF"),
    "non_planar_axis": (
        _sub(
            '<axis xyz="0 0 1"/>\n  </joint>\n  <joint name="joint2"',
            '<axis xyz="0 1 0"/>\n  </joint>\n  <joint name="joint2"',
        ),
        "joint 'joint1': <axis xyz> = 0 1 0",
    ),
    "tilted_origin": (
        _sub('<origin xyz="0.2 0.6 0" rpy="0 0 0"/>', '<origin xyz="0.2 0.6 0" rpy="0 0 0.3"/>'),
        "joint 'joint1': <origin rpy>",
    ),
    "prismatic": (
        _sub('name="joint2" type="revolute"', 'name="joint2" type="prismatic"'),
        "joint 'joint2': type 'prismatic'",
    ),
    "missing_inertial": (
        _sub(
            '<inertial><origin xyz="0.3 0 0"/><mass value="0.6"/>\n      '
            f'<inertia {_ROD} izz="0.0045"/></inertial>',
            "",
        ),
        "link 'link3': <inertial>",
    ),
    "off_axis_com": (
        _sub('<origin xyz="0.3 0 0"/>', '<origin xyz="0.3 0.01 0"/>'),
        "link 'link3': <inertial><origin> y",
    ),
    "off_line_joint": (
        _sub('<origin xyz="1 0 0"/>', '<origin xyz="1 0.2 0"/>'),
        "joint 'joint2': <origin> y",
    ),
    "no_passive_joint": (
        _sub('<limit effort="0"', '<limit effort="5"'),
        "joint 'joint3': joint 3 (the last) must be passive",
    ),
    "passive_not_last": (
        _sub('<limit effort="50"', '<limit effort="0"'),
        "joint 'joint2': joint 2 is passive",
    ),
    "revolute_without_limit": (
        _sub('\n    <limit effort="50" lower="-3.14" upper="3.14" velocity="10"/>', ""),
        "joint 'joint2': a revolute joint needs <limit",
    ),
    "mimic": (
        _sub('<limit effort="50"', '<mimic joint="joint1"/><limit effort="50"'),
        "joint 'joint2': <mimic>",
    ),
    "four_joints": (
        _sub(
            "</robot>",
            '<link name="link4"/><joint name="joint4" type="revolute">'
            '<parent link="tool"/><child link="link4"/><axis xyz="0 0 1"/>'
            '<limit effort="1" lower="0" upper="1" velocity="1"/></joint></robot>',
        ),
        "<robot>: 4 revolute/continuous joints",
    ),
    "two_joints": (
        _sub(_JOINT3, '<joint name="joint3" type="fixed">'),
        "<robot>: 2 revolute/continuous joints",
    ),
    "no_tip": (
        _sub(
            '<joint name="tip" type="fixed">\n    <parent link="link3"/><child link="tool"/>'
            '<origin xyz="0.6 0 0"/>\n  </joint>',
            "",
        ).replace('<link name="tool"/>', ""),
        "link 'link3': needs exactly one fixed joint",
    ),
    "nan_axis": (
        _sub('<axis xyz="0 0 1"/>', '<axis xyz="0 0 nan"/>'),
        "joint 'joint1': <axis xyz>",
    ),
    "nan_rpy": (_sub('rpy="0 0 0"', 'rpy="0 nan 0"'), "joint 'joint1': <origin rpy>"),
    "inf_origin": (
        _sub('<origin xyz="1 0 0"/>', '<origin xyz="inf 0 0"/>'),
        "joint 'joint2': <origin xyz> = inf 0 0: not finite",
    ),
    "zero_mass": (
        _sub('<mass value="0.6"/>', '<mass value="0"/>'),
        "link 'link3' (link 3): <inertial><mass> = 0.0",
    ),
    "zero_length": (
        _sub('<origin xyz="0.6 0 0"/>', '<origin xyz="0 0 0"/>'),
        "link 'link3' (link 3): the next joint's <origin> x",
    ),
    "negative_damping": (
        _sub('<limit effort="50"', '<dynamics damping="-1"/><limit effort="50"'),
        "joint 'joint2' <dynamics damping> = -1.0",
    ),
    "branching": (
        _sub(
            '<link name="tool"/>',
            '<link name="tool"/><link name="side"/><joint name="s" '
            'type="fixed"><parent link="link1"/><child link="side"/></joint>',
        ),
        "link 'link1': must have exactly one child joint",
    ),
    "two_roots": (
        _sub('<link name="tool"/>', '<link name="tool"/><link name="loose"/>'),
        "<robot>: links do not form one tree",
    ),
}


@pytest.mark.parametrize("name", list(REFUSALS))
def test_each_refusal_is_a_422_that_names_the_element(client: TestClient, name: str) -> None:
    text, expected = REFUSALS[name]
    response = client.post("/plan", json=_request(text))
    assert response.status_code == 422, response.text
    body = response.json()
    assert body["code"] == "urdf_invalid" and body["argument"] == "arm.urdf", body
    assert expected in body["detail"], body["detail"]


def test_the_urdf_text_is_bounded(client: TestClient, tmp_path: Path) -> None:
    long = SECTION4_URDF.replace("<robot", "<!--" + "x" * 70_000 + "--><robot")
    assert len(long) > rq.URDF_MAX_CHARS
    with make_client(tmp_path / "store", max_body_bytes=256 * 1024) as big:
        response = big.post("/plan", json=_request(long))
    assert response.status_code == 422, response.text
    assert response.json()["code"] == "request_invalid"
    assert response.json()["argument"] == "arm.urdf"
    # the default body limit comes first
    assert client.post("/plan", json=_request(long)).status_code == 413
    # a URDF beside the links is no arm at all
    mixed = SECTION4 | {"arm": {"urdf": SECTION4_URDF, "base": [0, 0]}}
    assert client.post("/plan", json=mixed).json()["code"] == "request_invalid"


def test_a_bad_link_list_still_names_its_field(client: TestClient) -> None:
    links = [{"length": 1, "mass": 1, "com": 0.5, "inertia": 0.1}] * 2 + [
        {"length": -1, "mass": 1, "com": 0.5, "inertia": 0.1}
    ]
    body = client.post("/plan", json=SECTION4 | {"arm": {"links": links}}).json()
    assert body["code"] == "request_invalid" and body["argument"] == "arm.links.2.length", body


def _mutations(seed: int, count: int) -> Iterator[str]:
    """Small random edits of the Section 4 URDF: a character cut, doubled or swapped, a
    number replaced, a tag dropped."""
    rng = random.Random(seed)
    text = SECTION4_URDF
    numbers = [m.span() for m in re.finditer(r"-?\d+(\.\d+)?", text)]
    tags = [m.span() for m in re.finditer(r"<[^>]*>", text)]
    odd = ["-1", "0", "1e308", "nan", "inf", "", "1e-300", "3.5", "x", "-0"]
    for _ in range(count):
        kind = rng.randrange(5)
        if kind == 0:
            i = rng.randrange(len(text))
            yield text[:i] + text[i + 1 :]
        elif kind == 1:
            i = rng.randrange(len(text))
            yield text[:i] + text[i] + text[i:]
        elif kind == 2:
            i = rng.randrange(len(text) - 1)
            yield text[:i] + text[i + 1] + text[i] + text[i + 2 :]
        elif kind == 3:
            a, b = rng.choice(numbers)
            yield text[:a] + rng.choice(odd) + text[b:]
        else:
            a, b = rng.choice(tags)
            yield text[:a] + text[b:]


def test_small_mutations_are_read_or_refused_never_crash() -> None:
    refused = 0
    for text in _mutations(seed=23, count=600):
        try:
            arm_from_urdf(text)
        except ServiceError as exc:
            assert exc.status == 422 and exc.argument == "arm.urdf", exc.detail
            refused += 1
    assert 100 < refused < 600  # both outcomes are exercised


def test_small_mutations_over_http_are_4xx_never_500(client: TestClient) -> None:
    statuses = []
    for text in _mutations(seed=5, count=40):
        # a short cheap plan for the mutations that still read as an arm
        response = client.post(
            "/plan", json=_request(text) | {"duration": 1.0, "sample_rate": 10.0}
        )
        assert response.status_code < 500, response.text
        statuses.append(response.status_code)
    assert 422 in statuses
