"""The house's floors, read from the source: every import of the extension's modules (at module
level or inside a function: a deferred import is still an arrow) goes down or stays on its floor,
the bpy-free floors never import Blender, and no modules import each other in a circle.

Parsed, not imported, so the test needs no Blender and sees every import a module can run."""

import ast
import os

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))

# Bottom to top. A module may import its own floor and the floors below it. The package's
# top-level names: a new module or folder must be given a floor here.
FLOORS = (
    ("constants", ("constants",)),                  # the shared spec: imports nothing
    ("bpy-free numerics", ("volume", "envelope", "reference", "modes", "segmentation", "paint.geometry")),
    ("shaders", ("gpu_shaders",)),                  # GLSL sources and their builders
    ("preferences", ("preferences",)),              # the add-on preferences, read below the engine
    ("engine", ("engine",)),                        # the RenderEngine, frame renderer, GPU caches
    ("properties", ("props",)),                     # Blender data: reads the engine's envelope_data
    ("user interface", ("operators", "ui", "paint")),
    ("registration", ("",)),                        # the package's __init__: register()
)
BPY_FREE = {"constants", "bpy-free numerics"}
# bpy-free modules on a higher floor (state the engine and the tool share)
BPY_FREE_MODULES = {"engine.preview", "paint.preview"}
BLENDER_MODULES = {"bpy", "gpu", "gpu_extras", "bpy_extras", "mathutils", "addon_utils", "bl_math", "bmesh"}

# Circles other work of issue 18 is removing (item 4: the importers' detect -> dicom -> streams
# -> detect); a circle passes while it lies inside one of these.
KNOWN_CIRCLES = ({"volume.importers.detect", "volume.importers.dicom", "volume.importers.streams"},)


def package_modules():
    """{dotted name relative to the package ('' for its __init__): file} of the extension."""
    modules = {}

    def walk(folder, prefix):
        for entry in sorted(os.listdir(folder)):
            path = os.path.join(folder, entry)
            if entry.endswith(".py"):
                name = entry[:-3]
                if name == "__init__":
                    modules[".".join(prefix)] = path
                else:
                    modules[".".join(prefix + [name])] = path
            elif os.path.isfile(os.path.join(path, "__init__.py")):
                walk(path, prefix + [entry])
    walk(ROOT, [])
    return modules


MODULES = package_modules()


def imports_of(name, path):
    """(extension modules, outside top-level modules) that the module at path imports."""
    tree = ast.parse(open(path, encoding="utf-8").read(), path)
    package = name.split(".") if path.endswith("__init__.py") else name.split(".")[:-1]
    package = [p for p in package if p]
    inside, outside = set(), set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            outside.update(alias.name.split(".")[0] for alias in node.names)
        elif isinstance(node, ast.ImportFrom):
            if node.level == 0:
                outside.add(node.module.split(".")[0])
                continue
            base = package[:len(package) - (node.level - 1)]
            assert len(base) == len(package) - (node.level - 1), f"{name}: import above the package"
            target = ".".join(base + (node.module.split(".") if node.module else []))
            for alias in node.names:
                submodule = f"{target}.{alias.name}" if target else alias.name
                inside.add(submodule if submodule in MODULES else target)
    return inside, outside


GRAPH = {name: imports_of(name, path) for name, path in MODULES.items()}


def floor_of(name):
    """Index of the floor a module lives on (its longest matching top-level name)."""
    best = None
    for index, (_, prefixes) in enumerate(FLOORS):
        for prefix in prefixes:
            if name == prefix or (prefix and name.startswith(prefix + ".")):
                if best is None or len(prefix) > best[1]:
                    best = (index, len(prefix))
    assert best is not None, f"module {name!r} has no floor in tests/test_layering.py FLOORS"
    return best[0]


def test_the_parser_sees_the_known_arrows():
    """The reading itself, on imports whose presence is certain: relative, deferred, and from a
    package's __init__."""
    assert "engine.volume_cache" in GRAPH["engine.render_engine"][0]
    assert "bpy" in GRAPH["engine.render_engine"][1]
    assert "engine.render_engine" in GRAPH[""][0]          # register(), inside a function
    assert "props" in GRAPH[""][0]
    assert "constants" in GRAPH["engine.frame"][0]           # `from .. import constants`


def test_every_module_has_a_floor():
    for name in MODULES:
        floor_of(name)


def test_no_import_goes_up_a_floor():
    up = []
    for name, (inside, _) in GRAPH.items():
        for target in inside:
            if floor_of(target) > floor_of(name):
                up.append(f"{name} ({FLOORS[floor_of(name)][0]}) imports {target} ({FLOORS[floor_of(target)][0]})")
    assert not up, "imports up the layering:\n" + "\n".join(sorted(up))


def test_bpy_free_floors_do_not_import_blender():
    assert BPY_FREE_MODULES <= set(MODULES), BPY_FREE_MODULES - set(MODULES)
    found = []
    for name, (_, outside) in GRAPH.items():
        if FLOORS[floor_of(name)][0] in BPY_FREE or name in BPY_FREE_MODULES:
            found += [f"{name} imports {m}" for m in sorted(outside & BLENDER_MODULES)]
    assert not found, "\n".join(found)


def test_constants_import_nothing():
    inside, outside = GRAPH["constants"]
    assert not inside and not outside


def strongly_connected(graph):
    """The graph's strongly connected components of more than one node (Tarjan, iterative)."""
    index, low, on_stack, stack, out, counter = {}, {}, set(), [], [], [0]
    for root in graph:
        if root in index:
            continue
        work = [(root, iter(sorted(graph[root])))]
        index[root] = low[root] = counter[0]
        counter[0] += 1
        stack.append(root)
        on_stack.add(root)
        while work:
            node, children = work[-1]
            child = next(children, None)
            if child is not None:
                if child not in index:
                    index[child] = low[child] = counter[0]
                    counter[0] += 1
                    stack.append(child)
                    on_stack.add(child)
                    work.append((child, iter(sorted(graph[child]))))
                elif child in on_stack:
                    low[node] = min(low[node], index[child])
                continue
            work.pop()
            if work:
                low[work[-1][0]] = min(low[work[-1][0]], low[node])
            if low[node] == index[node]:
                component = set()
                while True:
                    member = stack.pop()
                    on_stack.discard(member)
                    component.add(member)
                    if member == node:
                        break
                if len(component) > 1:
                    out.append(component)
    return out


def test_circle_finder_finds_circles():
    graph = {"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}, "e": {"e", "d"}}
    assert strongly_connected(graph) == [{"a", "b", "c"}]
    assert strongly_connected({"a": {"b"}, "b": set()}) == []


def test_no_import_circles():
    graph = {name: {t for t in inside if t != name} for name, (inside, _) in GRAPH.items()}
    circles = [c for c in strongly_connected(graph) if not any(c <= known for known in KNOWN_CIRCLES)]
    assert not circles, "modules importing each other in a circle: " + "; ".join(
        " <-> ".join(sorted(c)) for c in circles)
