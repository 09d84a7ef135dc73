# SPDX-License-Identifier: GPL-3.0-or-later
"""api.TransferOptions: one options type, from keywords, a JSON dict, the panel and batch.py."""

from __future__ import annotations

import json

import numpy as np
import pytest

pytestmark = pytest.mark.blender


def test_defaults_and_a_json_round_trip(api):
    options = api.TransferOptions(ratio=0.5, quality="precise", pin_group="")
    assert options.pin_group is None  # no group is no group, however it was spelled
    assert api.DEFAULT_OPTIONS == api.TransferOptions()
    text = json.dumps(options.to_dict())
    assert api.TransferOptions.from_dict(json.loads(text)) == options
    assert api.TransferOptions.from_dict({}) == api.DEFAULT_OPTIONS
    assert api.TransferOptions.names()[:3] == ("replace", "ratio", "method")


@pytest.mark.parametrize(
    ("values", "message"),
    [
        ({"ratio": "0.5"}, "ratio: expected a number, got '0.5'"),
        ({"ratio": 11}, r"ratio: expected a number in \[-10, 10\], got 11.0"),
        ({"ratio": True}, "ratio: expected a number, got True"),
        ({"replace": "yes"}, "replace: expected True or False, got 'yes'"),
        ({"bending": 1}, "bending: expected True or False, got 1"),
        ({"method": "affine"}, "method: expected one of stretch, deformation_gradient, offset"),
        ({"quality": "best"}, "quality: expected one of fast, balanced, precise"),
        ({"mask_group": 3}, "mask_group: expected a vertex group's name, got 3"),
        ({"ratios": 0.5}, "unknown option 'ratios'; the options are replace, ratio, method"),
    ],
)
def test_a_wrong_value_is_a_bad_option_naming_it(api, values, message):
    with pytest.raises(api.BadOptionError, match=message):
        api.TransferOptions.from_dict(values)


def test_keywords_change_an_options_object_and_an_unknown_one_is_a_type_error(scenes, api):
    source, target = scenes.head_pair()
    scenes.add_shape_key(source, "Smile", scenes.smooth_deformation(scenes.positions(source)))
    base = api.TransferOptions(ratio=0.5, method="offset")
    pending = api.compute_shape_key(source, "Smile", target, options=base, ratio=0.25)
    assert pending.recipe.options == api.TransferOptions(ratio=0.25, method="offset")
    rest, key = scenes.positions(source), scenes.key_positions(source, "Smile")
    expected = scenes.positions(target) + 0.25 * (key - rest)  # the offset copy at 0.25
    np.testing.assert_allclose(pending.local_positions, expected, atol=1e-5)
    with pytest.raises(TypeError, match="unexpected option 'ratios'"):
        api.compute_shape_key(source, "Smile", target, ratios=0.5)


def test_the_panel_settings_make_the_same_options(scenes, api):
    settings = scenes.bpy.context.scene.stretch_transfer
    settings.ratio, settings.quality, settings.mask_group = 0.7, "fast", "lips"
    settings.bending = False
    options = settings.options()
    assert options.ratio == pytest.approx(0.7)  # a Blender float property holds float32
    expected = api.TransferOptions(ratio=options.ratio, quality="fast", mask_group="lips")
    assert options == api.TransferOptions.from_keywords({"bending": False}, expected)


def test_every_place_that_shows_or_reads_an_option_is_made_from_the_one_table(scenes, api):
    """The panel, the key records, batch.py, job files and TransferOptions: one row each."""
    from command_line import arguments, job_files

    bpy = scenes.bpy
    settings = bpy.context.scene.stretch_transfer.bl_rna.properties
    records = bpy.types.Object.bl_rna.properties["stretch_transfer_keys"].fixed_type.properties
    parser = arguments.build_parser()
    given = {o for action in parser._actions for o in action.option_strings}
    assert api.TransferOptions.names() == tuple(o.name for o in api.TRANSFER_OPTIONS)
    for option in api.TRANSFER_OPTIONS:
        assert getattr(api.DEFAULT_OPTIONS, option.name) == option.default, option.name
        shown = settings[option.name]
        assert (shown.name, shown.description) == (option.label, option.description)
        if option.kind in ("flag", "switch", "choice"):
            assert shown.default == option.default, option.name
        if option.kind == "choice":
            assert tuple(item.identifier for item in shown.enum_items) == option.choice_names
        assert (option.name in records) == option.recorded or option.name == "ratio"
        assert option.option in given, option.option
        assert option.name in job_files.TASK_FIELDS, option.name
