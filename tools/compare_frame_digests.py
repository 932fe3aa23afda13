"""Compare two MIDA_FRAME_DIGESTS files (tests/conftest.py): every frame that a test rendered in
both runs must have the same digest. Prints the differing frames; exit 1 if any differ.

    python tools/compare_frame_digests.py before.txt after.txt
"""

import sys


def read(path):
    frames = {}
    with open(path, encoding="utf-8") as fh:
        for line in fh:
            test, index, digest = line.rsplit(" ", 2)
            frames[(test, int(index))] = digest.strip()
    return frames


def main(before_path, after_path):
    before, after = read(before_path), read(after_path)
    common = sorted(set(before) & set(after))
    differ = [key for key in common if before[key] != after[key]]
    for test, index in differ:
        print(f"differs: {test} frame {index}")
    only = len(set(before) ^ set(after))
    print(f"{len(common)} frames in both runs, {len(differ)} differ, {only} in one run only")
    return 1 if differ else 0


if __name__ == "__main__":
    sys.exit(main(*sys.argv[1:3]))
