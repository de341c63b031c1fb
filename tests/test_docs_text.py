"""What the README and the user guide say of the product matches the product."""

from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def test_the_readme_does_not_say_the_sampler_is_missing():
    readme = (ROOT / "README.md").read_text()
    assert "not in this release" not in readme
    assert "sampler proposes" in readme


def test_the_user_guide_says_training_runs_in_the_model_tab_too():
    guide = (ROOT / "docs" / "user-guide.md").read_text()
    assert "Training and evaluation run from the terminal" not in guide
    assert "**Model** tab" in guide


def test_docs_gui_names_the_simulated_rig_s_own_video_size():
    from usdemo.acquire.rig import simulated_config

    video = simulated_config().devices["video"]
    text = (ROOT / "docs" / "gui.md").read_text()
    assert f"simulated rig runs {video['width']} × {video['height']} at {video['fps']:g} fps" in text
    assert "--frames k-1" in text  # the Guide view counts frames from 1, the command line from 0


def test_the_model_tab_s_views_are_pictured_and_every_picture_exists():
    import re

    for page in ("user-guide.md", "gui.md"):
        text = (ROOT / "docs" / page).read_text()
        for name in ("model-tab.png", "runs-view.png", "ablation-view.png", "guide-view.png"):
            assert f"(img/{name})" in text, f"docs/{page} does not show img/{name}"
        for image in re.findall(r"!\[[^\]]*\]\((img/[^)]+)\)", text):
            assert (ROOT / "docs" / image).is_file(), f"docs/{page} shows {image}, which does not exist"
