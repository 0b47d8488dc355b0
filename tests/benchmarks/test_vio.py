"""benchmarks/vio.py: which sequences a selection of scenes, variants and difficulties runs."""


def test_the_selection_picks_scenes_variants_and_difficulties(load_script):
    vio = load_script("vio")
    every = list(vio.sequences(False))
    assert len(every) == 3 * 3 * 2 and {r[0] for r in every} == set(vio.DIFFICULTIES)
    easy_blur = list(vio.sequences(False, ["blur+distortion"], None, ["easy"]))
    assert [(r[0], r[1], r[3]) for r in easy_blur] == [("easy", s, "blur+distortion") for s in (101, 102, 103)]
    assert all(r[4] is True and r[5] for r in easy_blur)           # motion blur on, a distortion model named
    quick = list(vio.sequences(True))
    assert [(r[0], r[1], r[3]) for r in quick] == [(d, 101, "plain") for d in vio.DIFFICULTIES]


def test_the_recorded_command_reruns_the_same_selection(load_script):
    import argparse

    vio = load_script("vio")
    args = argparse.Namespace(quick=False, trackers="gtsam_vio", variants="blur+distortion", scenes=None,
                              difficulties="easy", duration=30.0, append=True)
    assert vio.command_line(args) == ("python benchmarks/vio.py --trackers gtsam_vio --variants blur+distortion "
                                      "--difficulties easy --duration 30 --append")
