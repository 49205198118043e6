#!/usr/bin/env bash
# Build the parallel-HDF5 Python stack (h5py with the "mpio" driver) on Debian.
#
# Debian's mpich and libhdf5-mpich-dev, then mpi4py and h5py compiled from
# source against them (CC=mpicc, HDF5_MPI=ON) in a virtual environment cached
# OUTSIDE the clone, so CI and later sessions skip the ~8 minute build:
#
#     PARSPH_PHDF5_VENV=${PARSPH_PHDF5_VENV:-$HOME/.cache/parsph/phdf5-venv}
#
# The build is skipped when that venv already has h5py.get_config().mpi True.
# Use that venv's python with Debian's /usr/bin/mpiexec.mpich; never mix it with
# the mpiexec of the PyPI mpich wheel (different MPI library).
set -euo pipefail
venv="${PARSPH_PHDF5_VENV:-$HOME/.cache/parsph/phdf5-venv}"
mpiexec_deb=/usr/bin/mpiexec.mpich

have_mpio() {
    [ -x "$venv/bin/python" ] && [ -x "$mpiexec_deb" ] &&
        "$venv/bin/python" -c 'import sys, h5py, mpi4py, numba, matplotlib, pytest, pytest_mpi
sys.exit(0 if h5py.get_config().mpi else 1)' 2>/dev/null
}

if have_mpio; then
    echo "build_phdf5: cached parallel h5py in $venv"
    exit 0
fi

start=$(date +%s)
export DEBIAN_FRONTEND=noninteractive
apt-get update -q
apt-get install -y -q libhdf5-mpich-dev mpich pkg-config

# Debian puts the mpich flavour of HDF5 in its own include and lib folders.
hdf5_inc=$(dpkg -L libhdf5-mpich-dev | grep -E '/include/hdf5/mpich$' | head -n 1)
hdf5_lib=$(dpkg -L libhdf5-mpich-dev | grep -E '/lib/.*hdf5/mpich$' | head -n 1)
if [ -z "$hdf5_inc" ] || [ -z "$hdf5_lib" ]; then
    echo "build_phdf5: cannot find the mpich HDF5 folders of libhdf5-mpich-dev" >&2
    exit 1
fi
mpicc_deb=/usr/bin/mpicc.mpich

mkdir -p "$(dirname "$venv")"
[ -x "$venv/bin/python" ] || python3 -m venv "$venv"
"$venv/bin/python" -m pip install -q --upgrade pip setuptools wheel
"$venv/bin/python" -m pip install -q numpy numba matplotlib pytest pytest-mpi "cython>=3" pkgconfig
# mpi4py first: h5py's build imports it
CC="$mpicc_deb" MPICC="$mpicc_deb" \
    "$venv/bin/python" -m pip install -q --no-build-isolation --no-binary mpi4py mpi4py
CC="$mpicc_deb" HDF5_MPI=ON HDF5_INCLUDEDIR="$hdf5_inc" HDF5_LIBDIR="$hdf5_lib" \
    "$venv/bin/python" -m pip install -q --no-build-isolation --no-binary h5py h5py
if ! have_mpio; then
    echo "build_phdf5: built, but h5py in $venv has no MPI support" >&2
    exit 1
fi
echo "build_phdf5: built $venv in $(($(date +%s) - start)) s (HDF5 $hdf5_inc, $hdf5_lib)"
