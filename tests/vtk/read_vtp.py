"""Reads .vtp files with VTK's own XML PolyData reader and prints what they hold as JSON.

Used by tests/tests/e2e/vtk.rs: `python3 read_vtp.py FILE...` prints one JSON object per
file, in order, as a JSON list: the counts of points, verts, lines and cells, every cell's
type and point ids, the points, every point-data, cell-data and field-data array by name.
Any error or warning VTK reports while reading makes it exit 1 with VTK's message.
"""

import json
import sys

from vtkmodules.vtkCommonCore import vtkOutputWindow, vtkStringOutputWindow
from vtkmodules.vtkIOXML import vtkXMLPolyDataReader


def arrays(data):
    out = {}
    for k in range(data.GetNumberOfArrays()):
        a = data.GetArray(k)
        n, c = a.GetNumberOfTuples(), a.GetNumberOfComponents()
        values = [a.GetComponent(t, j) for t in range(n) for j in range(c)]
        out[a.GetName()] = {"components": c, "type": a.GetDataTypeAsString(), "values": values}
    return out


def read(path, log):
    reader = vtkXMLPolyDataReader()
    reader.SetFileName(path)
    reader.Update()
    if log.GetOutput():
        sys.exit(f"{path}: VTK reported: {log.GetOutput()}")
    if reader.GetErrorCode() != 0:
        sys.exit(f"{path}: VTK error code {reader.GetErrorCode()}")
    pd = reader.GetOutput()
    cells = []
    for k in range(pd.GetNumberOfCells()):
        cell = pd.GetCell(k)
        cells.append([cell.GetCellType()] + [cell.GetPointId(j) for j in range(cell.GetNumberOfPoints())])
    points = [list(pd.GetPoint(k)) for k in range(pd.GetNumberOfPoints())]
    return {
        "points": pd.GetNumberOfPoints(),
        "verts": pd.GetNumberOfVerts(),
        "lines": pd.GetNumberOfLines(),
        "polys": pd.GetNumberOfPolys(),
        "cells": cells,
        "xyz": points,
        "point_data": arrays(pd.GetPointData()),
        "cell_data": arrays(pd.GetCellData()),
        "field_data": arrays(pd.GetFieldData()),
    }


def main():
    log = vtkStringOutputWindow()
    vtkOutputWindow.SetInstance(log)
    print(json.dumps([read(p, log) for p in sys.argv[1:]]))


if __name__ == "__main__":
    main()
