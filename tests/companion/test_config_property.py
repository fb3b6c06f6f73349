"""Every key of every section of paddypilot.toml, with any value: accepted as given or
refused with a ConfigError naming the section, the key and the value (issue 8)."""

import dataclasses
import math
import types
import typing
from typing import Any, Literal, get_args, get_origin

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from paddypilot.companion.config import ConfigError, parse_config, tables

#: The camera section needs these to exist at all.
CAMERA_REQUIRED = {"height_m": 1.2, "pitch_deg": 35.0, "hfov_deg": 70.0}

FIELDS = [(section, f.name, typing.get_type_hints(cls)[f.name])
          for section, cls in tables().items() for f in dataclasses.fields(cls)
          if f.init and not dataclasses.is_dataclass(typing.get_type_hints(cls)[f.name])]

# TOML can spell every one of these (nan and inf included).
any_toml_value = st.one_of(
    st.booleans(), st.integers(-10**9, 10**9),
    st.floats(allow_nan=True, allow_infinity=True), st.text(max_size=12),
    st.lists(st.floats(-10, 10), max_size=6), st.dictionaries(st.text(max_size=3),
                                                              st.integers(), max_size=2))


def values_for(hint: Any) -> st.SearchStrategy:
    """Values of the field's own type (mostly) and of any other type (sometimes)."""
    origin = get_origin(hint)
    if origin is Literal:
        own = st.sampled_from(get_args(hint))
    elif hint is bool:
        own = st.booleans()
    elif hint is int:
        own = st.integers(-10**6, 10**6)
    elif hint is float or (origin in (typing.Union, types.UnionType)
                           and float in get_args(hint)):
        own = st.one_of(st.floats(allow_nan=True, allow_infinity=True),
                        st.floats(-1e3, 1e3), st.integers(-1000, 1000))
    elif origin is tuple:
        own = st.lists(st.floats(allow_nan=True, allow_infinity=True), max_size=8)
    else:
        own = st.text(max_size=12)
    return st.one_of(own, own, own, any_toml_value)


def document(section: str, key: str, value: Any) -> dict:
    """A TOML document setting one key of a (dotted: ``run.link``) table."""
    table = dict(CAMERA_REQUIRED) if section == "camera" else {}
    table[key] = value
    for name in reversed(section.split(".")):
        table = {name: table}
    return table


def built_table(cfg: Any, section: str) -> Any:
    for name in section.split("."):
        cfg = getattr(cfg, name)
    return cfg


def finite_numbers(obj: Any) -> bool:
    for f in dataclasses.fields(obj):
        v = getattr(obj, f.name)
        vals = v if isinstance(v, tuple) else (v,)
        if any(isinstance(x, float) and not math.isfinite(x) for x in vals):
            return False
    return True


@settings(max_examples=600, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.data())
def test_every_key_takes_a_valid_value_or_names_what_is_wrong(data):
    section, key, hint = data.draw(st.sampled_from(FIELDS), label="field")
    value = data.draw(values_for(hint), label="value")
    try:
        cfg = parse_config(document(section, key, value))
    except ConfigError as e:
        msg = str(e)
        assert f"[{section}]" in msg, msg
        assert key in msg, msg
        shown = {str(value), repr(value)}
        if isinstance(value, float):
            shown.add(format(value, "g"))
        assert any(s in msg for s in shown), msg
        return
    built = built_table(cfg, section)
    got = getattr(built, key)
    assert got == value or (isinstance(got, tuple) and list(got) == list(value)), (got, value)
    assert finite_numbers(built), f"[{section}] {key} = {value!r} was accepted"


@pytest.mark.parametrize(("section", "key", "hint"), FIELDS,
                         ids=[f"{s}.{k}" for s, k, _ in FIELDS])
def test_every_key_refuses_a_value_of_the_wrong_kind(section, key, hint):
    origin = get_origin(hint)
    is_text = hint is str or origin is Literal or str in get_args(hint)
    is_number = hint in (int, float) or float in get_args(hint) or int in get_args(hint)
    bad = [3] if is_text and is_number else 3.5 if is_text else "three"
    with pytest.raises(ConfigError) as e:
        parse_config(document(section, key, bad))
    assert f"[{section}]" in str(e.value) and key in str(e.value) and str(bad) in str(e.value)


def test_the_autopilot_link_is_a_table_of_the_run_section():
    cfg = parse_config({"run": {"link": {"connection": "tcp:127.0.0.1:5760",
                                         "quiet_s": 0.4}}})
    assert cfg.run.link.connection == "tcp:127.0.0.1:5760" and cfg.run.link.quiet_s == 0.4
    with pytest.raises(ConfigError, match=r"\[run\] link = 'tcp:1.2.3.4:5760': must be a table"):
        parse_config({"run": {"link": "tcp:1.2.3.4:5760"}})
    with pytest.raises(ConfigError, match=r"\[run.link\]: unknown key\(s\) \['mavlink'\]"):
        parse_config({"run": {"link": {"mavlink": "tcp:127.0.0.1:5760"}}})
    with pytest.raises(ConfigError, match=r"\[run.link\] quiet_s = 2.0: need 0 < quiet_s"):
        parse_config({"run": {"link": {"quiet_s": 2.0}}})


def test_record_is_a_switch_not_a_string():
    from paddypilot.companion.config import ConfigError, parse_config

    assert parse_config({"run": {"record": True}}).run.record is True
    with pytest.raises(ConfigError, match=r"\[run\] record = 'no': expected true or false"):
        parse_config({"run": {"record": "no"}})


def test_an_unknown_key_is_answered_with_what_it_was_probably_meant_to_be():
    """A misspelt key or section gets the near spelling; a key in the wrong section, or
    outside any, gets the section it belongs to."""
    cases = [({"detector": {"strip_heigth_px": 20}}, "did you mean 'strip_height_px'?"),
             ({"guidanc": {"row_spacing_m": 0.3}}, "did you mean 'guidance'?"),
             ({"row_spacing_m": 0.3}, "'row_spacing_m' is a key of [guidance]"),
             ({"detector": {"row_spacing_m": 0.3}}, "'row_spacing_m' is a key of [guidance]"),
             ({"run": {"connection": "udpin:0.0.0.0:14550"}},
              "'connection' is a key of [run.link]")]
    for document, hint in cases:
        with pytest.raises(ConfigError) as e:
            parse_config(document)
        assert hint in str(e.value), (document, str(e.value))
    with pytest.raises(ConfigError) as e:  # nothing near: no guess
        parse_config({"detector": {"zzz": 1}})
    assert "did you mean" not in str(e.value) and "is a key of" not in str(e.value)
