//! Criterion micro-benchmarks of the engine's parts, so that a regression shows where it is:
//! one full time step of a dense settled packing, its two parts (the force loop with the
//! second half kick, and the drift with the first half kick), a Verlet list rebuild, and the
//! cell-list pair search. Run: `cargo bench -p dem --bench engine`.
//! The packing (about 2,800 grains, the LAMMPS reference box) is settled once per run.

use criterion::{criterion_group, criterion_main, Criterion};
use dem::neighbours::{CellGrid, Domain, PairList};
use dem::system::{PlateState, System};

fn settled() -> (dem::Packing, Domain) {
    let packing = dem::bench::bench_packing(2800).expect("bench packing settles");
    let domain = Domain {
        width: packing.width,
        height: None,
    };
    (packing, domain)
}

fn engine(c: &mut Criterion) {
    let (packing, domain) = settled();
    let law = packing.params.contact_law();
    let still = PlateState {
        displacement: 0.0,
        velocity: 0.0,
    };
    let mut sys = System::with_history(
        packing.grains.clone(),
        domain,
        law,
        5e-4,
        1.0,
        &packing.history,
    );
    c.bench_function("step (force loop + integrator), 2,800 grains", |b| {
        b.iter(|| sys.advance(still).expect("stable"))
    });
    c.bench_function("force loop (pair forces, sums, kick), 2,800 grains", |b| {
        b.iter(|| dem::bench::force_loop(&mut sys))
    });
    c.bench_function(
        "drift (first half kick, drift, list check), 2,800 grains",
        |b| b.iter(|| dem::bench::drift(&mut sys)),
    );
    let grains = packing.grains.clone();
    c.bench_function("Verlet list rebuild, 2,800 grains", |b| {
        let mut list = PairList::new(0.3);
        b.iter(|| list.rebuild(&grains, &domain, |_, _| 1.0))
    });
    c.bench_function("cell-list pair search, 2,800 grains", |b| {
        b.iter(|| {
            let grid = CellGrid::new(&grains, &domain, 0.3).expect("cells");
            grid.pairs(&grains, &domain, 0.3)
        })
    });
}

criterion_group! {
    name = benches;
    config = Criterion::default().sample_size(20);
    targets = engine
}
criterion_main!(benches);
