//! `cairn-kb`: CAIRN's domain knowledge as data, with its typed loader, validator and retriever.

pub mod network;
