//! Procedural maps: generating a 3 km map and writing it as GeoJSON, per kind. Target
//! (issue 19): well under a second per map, so a corpus of dozens costs nothing.

use cairn_proto::LatLon;
use cairn_sim::world::procedural::{MapKind, generate, to_geojson};
use criterion::{Criterion, criterion_group, criterion_main};

fn procedural(c: &mut Criterion) {
    let mut g = c.benchmark_group("procedural_3km");
    g.sample_size(10);
    for kind in MapKind::ALL {
        g.bench_function(kind.to_string(), |b| {
            b.iter(|| to_geojson(&generate(kind, 1, LatLon::new(45.0, 7.0), 3.0)))
        });
    }
    g.finish();
}

criterion_group!(benches, procedural);
criterion_main!(benches);
