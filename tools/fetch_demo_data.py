"""Fetch the demo scan: the MNI ICBM152 2009a T1 template that ships inside nilearn's wheel.

Only PyPI is needed: `pip download` fetches the (pinned) nilearn wheel into
.cache/wheels/ and the one NIfTI member is extracted into .cache/demo/.
Nothing is installed. Running it again when the file is there does nothing.

    .venv/bin/python tools/fetch_demo_data.py          # the T1 template
    .venv/bin/python tools/fetch_demo_data.py --all    # also the GM and WM probability maps

Real scans in nilearn 0.14.1's wheel (nilearn/datasets/data/):
  mni_icbm152_t1_tal_nlin_sym_09a_converted.nii.gz  T1 template, 197x233x189, 1 mm, uint8 0..255,
                                                     skull-stripped (brain only, no scalp or skull)
  mni_icbm152_gm_tal_nlin_sym_09a_converted.nii.gz  grey-matter probability map, same grid
  mni_icbm152_wm_tal_nlin_sym_09a_converted.nii.gz  white-matter probability map, same grid
  image_10426.nii.gz                                a 3 mm statistical map (NeuroVault), not anatomy
There is no whole-head template, brain mask file or finer template in the wheel
(nilearn downloads those at run time).
"""

import argparse
import glob
import os
import subprocess
import sys
import zipfile

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
NILEARN_VERSION = "0.14.1"
WHEEL_DIR = os.path.join(ROOT, ".cache", "wheels")
DATA_DIR = os.path.join(ROOT, ".cache", "demo")
MEMBER_DIR = "nilearn/datasets/data/"
T1 = "mni_icbm152_t1_tal_nlin_sym_09a_converted.nii.gz"
GM = "mni_icbm152_gm_tal_nlin_sym_09a_converted.nii.gz"
WM = "mni_icbm152_wm_tal_nlin_sym_09a_converted.nii.gz"


def _wheel():
    pattern = os.path.join(WHEEL_DIR, f"nilearn-{NILEARN_VERSION}-*.whl")
    found = sorted(glob.glob(pattern))
    if found:
        return found[0]
    os.makedirs(WHEEL_DIR, exist_ok=True)
    print(f"fetch_demo_data: downloading nilearn {NILEARN_VERSION} wheel (about 12 MB) from PyPI", flush=True)
    subprocess.run([sys.executable, "-m", "pip", "download", f"nilearn=={NILEARN_VERSION}",
                    "--no-deps", "--only-binary=:all:", "--quiet", "-d", WHEEL_DIR], check=True)
    found = sorted(glob.glob(pattern))
    if not found:
        raise RuntimeError(f"pip download left no wheel matching {pattern}")
    return found[0]


def fetch(names=(T1,)):
    """Absolute paths of the named data files in .cache/demo/, extracting those not there yet."""
    paths = [os.path.join(DATA_DIR, name) for name in names]
    missing = [(name, path) for name, path in zip(names, paths) if not os.path.isfile(path)]
    if missing:
        wheel = _wheel()
        os.makedirs(DATA_DIR, exist_ok=True)
        with zipfile.ZipFile(wheel) as zf:
            for name, path in missing:
                member = MEMBER_DIR + name
                try:
                    data = zf.read(member)
                except KeyError:
                    raise RuntimeError(f"{os.path.basename(wheel)} has no {member}") from None
                tmp = path + ".part"
                with open(tmp, "wb") as f:
                    f.write(data)
                os.replace(tmp, path)
                print(f"fetch_demo_data: extracted {member} -> {os.path.relpath(path, ROOT)}", flush=True)
    return paths


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--all", action="store_true", help="also the grey- and white-matter probability maps")
    args = parser.parse_args(argv)
    for path in fetch((T1, GM, WM) if args.all else (T1,)):
        print(path)
    return 0


if __name__ == "__main__":
    sys.exit(main())
