"""Read shearband's VTK files back with independent readers: meshio (the
particles' .vtu) and VTK's own XML readers (.vtu, .vtp and the .pvd series).

Usage: read_vtk.py VTK_DIR PARTICLES PARTICLE_ARRAYS CONTACT_ARRAYS
(array names comma-separated). Prints one JSON line per file: what the
readers found; exits non-zero when a reader fails or a count or field is
missing.
"""
import json
import os
import sys
import xml.etree.ElementTree as ET

import meshio
import vtk
from vtk.util.numpy_support import vtk_to_numpy

vtk_dir, n, particle_arrays, contact_arrays = sys.argv[1:5]
n = int(n)
particle_arrays = particle_arrays.split(",")
contact_arrays = contact_arrays.split(",")


def fail(msg):
    print(msg, file=sys.stderr)
    sys.exit(1)


def series(pvd):
    root = ET.parse(os.path.join(vtk_dir, pvd)).getroot()
    if root.get("type") != "Collection":
        fail(f"{pvd}: not a Collection")
    return [(float(d.get("timestep")), d.get("file")) for d in root.iter("DataSet")]


def read(reader_class, path):
    reader = reader_class()
    reader.SetFileName(path)
    reader.Update()
    return reader.GetOutput()


particles = series("particles.pvd")
contacts = series("contacts.pvd")
if not particles or len(particles) != len(contacts):
    fail(f"series: {len(particles)} particle files, {len(contacts)} contact files")
for (g, vtu), (g2, vtp) in zip(particles, contacts):
    if g != g2:
        fail(f"time steps differ: {g} vs {g2}")
    path = os.path.join(vtk_dir, vtu)
    mesh = meshio.read(path)
    if len(mesh.points) != n:
        fail(f"{vtu}: meshio reads {len(mesh.points)} points, not {n}")
    missing = [a for a in particle_arrays if a not in mesh.point_data]
    if missing:
        fail(f"{vtu}: meshio finds no {missing}")
    grid = read(vtk.vtkXMLUnstructuredGridReader, path)
    if grid.GetNumberOfPoints() != n or grid.GetNumberOfCells() != n:
        fail(f"{vtu}: vtk reads {grid.GetNumberOfPoints()} points, {grid.GetNumberOfCells()} cells")
    pd = grid.GetPointData()
    for a in particle_arrays:
        arr = pd.GetArray(a)
        if arr is None or arr.GetNumberOfTuples() != n:
            fail(f"{vtu}: vtk finds no array {a} of {n} tuples")
    shear = vtk_to_numpy(pd.GetArray("shear_strain"))
    same = float(abs(shear - mesh.point_data["shear_strain"].reshape(-1)).max())
    poly = read(vtk.vtkXMLPolyDataReader, os.path.join(vtk_dir, vtp))
    lines = poly.GetNumberOfLines()
    if lines == 0 or poly.GetNumberOfPoints() != 2 * lines:
        fail(f"{vtp}: {lines} lines, {poly.GetNumberOfPoints()} points")
    cd = poly.GetCellData()
    for a in contact_arrays:
        arr = cd.GetArray(a)
        if arr is None or arr.GetNumberOfTuples() != lines:
            fail(f"{vtp}: vtk finds no cell array {a} of {lines} tuples")
    normal = vtk_to_numpy(cd.GetArray("normal_force"))
    print(json.dumps({
        "timestep": g,
        "particles": int(grid.GetNumberOfPoints()),
        "contacts": int(lines),
        "mean_shear_strain": float(shear.mean()),
        "readers_differ_by": same,
        "min_normal_force": float(normal.min()),
        "gamma_over_delta0": float(vtk_to_numpy(grid.GetFieldData().GetArray("gamma_over_delta0"))[0]),
    }))
