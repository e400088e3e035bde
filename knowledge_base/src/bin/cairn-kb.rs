//! `cairn-kb`: knowledge-base tools.
//!
//! `cairn-kb import-osm AREA.osm.pbf --bbox S,W,N,E --out MAP.geojson [--name NAME]
//! [--dem FILE.hgt] [--eco-region temperate|dry|urban] [--terrain mountainous|flat]` imports an
//! OpenStreetMap extract into a CAIRN map (see `cairn_kb::osm` for the tag table), checks that
//! the map reader accepts it, and prints one summary line per kind to stderr.

use anyhow::{Result, bail};
use cairn_kb::osm::{Bbox, ImportOptions, import_file};
use cairn_kb::{EcoRegion, MapData, Terrain};
use clap::{Parser, Subcommand, ValueEnum};
use std::path::PathBuf;
use std::time::Instant;

#[derive(Parser)]
#[command(name = "cairn-kb", about = "CAIRN knowledge-base tools")]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Import an OpenStreetMap extract (.osm.pbf or .osm XML) into a CAIRN map GeoJSON.
    ImportOsm {
        /// The extract: AREA.osm.pbf (or AREA.osm).
        input: PathBuf,
        /// The map's area: south,west,north,east in degrees.
        #[arg(long, allow_hyphen_values = true)]
        bbox: String,
        /// Where to write the map.
        #[arg(long)]
        out: PathBuf,
        /// The map's name (default: the input's file stem).
        #[arg(long)]
        name: Option<String>,
        /// An SRTM .hgt tile covering the bbox: adds an elevation grid and sets the terrain.
        #[arg(long)]
        dem: Option<PathBuf>,
        /// ISRID eco-region of the area.
        #[arg(long, value_enum, default_value_t = Eco::Temperate)]
        eco_region: Eco,
        /// ISRID terrain, instead of the one derived from the DEM (flat without one).
        #[arg(long, value_enum)]
        terrain: Option<Relief>,
    },
}

#[derive(Clone, Copy, ValueEnum)]
enum Eco {
    Temperate,
    Dry,
    Urban,
}

#[derive(Clone, Copy, ValueEnum)]
enum Relief {
    Mountainous,
    Flat,
}

fn main() -> Result<()> {
    match Cli::parse().command {
        Command::ImportOsm {
            input,
            bbox,
            out,
            name,
            dem,
            eco_region,
            terrain,
        } => {
            let bbox = Bbox::parse(&bbox)?;
            let mut opts = ImportOptions::new(bbox);
            opts.name = name;
            opts.dem = dem;
            opts.eco_region = match eco_region {
                Eco::Temperate => EcoRegion::Temperate,
                Eco::Dry => EcoRegion::Dry,
                Eco::Urban => EcoRegion::Urban,
            };
            opts.terrain = terrain.map(|t| match t {
                Relief::Mountainous => Terrain::Mountainous,
                Relief::Flat => Terrain::Flat,
            });
            let start = Instant::now();
            let import = import_file(&input, &opts)?;
            let json = import.to_json();
            if let Err(e) = MapData::parse(&out.display().to_string(), &json) {
                bail!("the imported map does not pass the map reader: {e}");
            }
            import.write(&out)?;
            let features: usize = import.counts.values().map(|t| t.kept).sum();
            for line in import.summary() {
                eprintln!("{line}");
            }
            for note in &import.notes {
                eprintln!("note: {note}");
            }
            eprintln!(
                "{}: {features} features, {:.1} km², {} KB, in {:.2} s",
                out.display(),
                bbox.area_km2(),
                json.len() / 1024,
                start.elapsed().as_secs_f64()
            );
            Ok(())
        }
    }
}
