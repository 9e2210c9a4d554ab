"""The labeller's POST body, read by `labels.payloads.label_request` straight from bytes: every body is either one
request (keys once each, label 0, 1 or None) or a 400 whose line is one of a few, the same for any order of
problems the pydantic model finds."""

from __future__ import annotations

import json

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from handover_cli.labels.payloads import ApiError, LabelRequest, label_request

NOT_AN_OBJECT = 'body must be an object {"keys": [...], "label": 0|1|null}'
BOTH = 'give both "keys" and "label" (null clears)'
KEYS = '"keys" must be a non-empty list of frame keys (strings)'


def problem(body: str) -> tuple[int, str]:
    with pytest.raises(ApiError) as err:
        label_request(body.encode())
    return err.value.status, err.value.message


@pytest.mark.parametrize(
    "body,message",
    [
        ("[1, 2]", NOT_AN_OBJECT),
        ("null", NOT_AN_OBJECT),
        ('{"keys": ["a"], "label": 1, "x": 2}', "unknown field: x"),
        ('{"zz": 1, "keys": 3, "aa": 2}', "unknown fields: aa, zz"),  # before the missing label and the bad keys
        ('{"keys": ["a"]}', BOTH),
        ('{"label": 1}', BOTH),
        ("{}", BOTH),
        ('{"keys": "a", "label": 7}', KEYS),  # keys before label
        ('{"keys": [], "label": 1}', KEYS),
        ('{"keys": ["a", 3], "label": 1}', KEYS),
        ('{"keys": ["a"], "label": 7}', '"label" must be 0, 1 or null, got 7'),
        ('{"keys": ["a"], "label": true}', '"label" must be 0, 1 or null, got true'),
        ('{"keys": ["a"], "label": false}', '"label" must be 0, 1 or null, got false'),
        ('{"keys": ["a"], "label": "1"}', '"label" must be 0, 1 or null, got "1"'),
        ('{"keys": ["a"], "label": [1]}', '"label" must be 0, 1 or null, got [1]'),
        ('{"keys": ["a"], "label": NaN}', '"label" must be 0, 1 or null, got NaN'),
    ],
)
def test_a_bad_body_is_a_400_with_one_exact_line(body, message):
    assert problem(body) == (400, message)


def test_a_request_names_each_frame_once_in_order_and_takes_a_whole_float_label():
    assert label_request(b'{"keys": ["b", "a", "b"], "label": null}') == LabelRequest(keys=["b", "a"], label=None)
    assert label_request(b'{"label": 1.0, "keys": ["a"]}').label == 1


JSON_VALUES = st.recursive(
    st.none() | st.booleans() | st.integers() | st.floats() | st.text(max_size=5),
    lambda inner: st.lists(inner, max_size=3) | st.dictionaries(st.text(max_size=5), inner, max_size=3),
    max_leaves=8,
)
BODIES = JSON_VALUES | st.fixed_dictionaries({"keys": JSON_VALUES, "label": JSON_VALUES}, optional={"x": JSON_VALUES})


@settings(max_examples=300, deadline=None)
@given(BODIES)
def test_any_json_body_is_a_request_or_one_known_line(body):
    try:
        request = label_request(json.dumps(body).encode())
    except ApiError as err:
        assert err.status == 400
        assert err.message in (NOT_AN_OBJECT, BOTH, KEYS) or err.message.startswith(
            ("unknown field: ", "unknown fields: ", '"label" must be 0, 1 or null, got ')
        )
    else:
        assert request.label in (0, 1, None) and type(request.label) is not bool
        assert request.keys == list(dict.fromkeys(body["keys"])) and set(body) == {"keys", "label"}
