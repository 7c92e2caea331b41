//! The design routes: `GET /api/design` (the active design as the views draw it), `GET
//! /api/designs` (the design files beside it) and `POST /api/design/active` (switch: an operator
//! action). Only a file listed by `/api/designs` can be chosen — a name, never a path — so no
//! request can reach a file outside the design folder.

use std::path::{Path, PathBuf};
use std::sync::Arc;

use axum::Json;
use axum::extract::State;
use axum::http::StatusCode;
use axum::response::{IntoResponse, Response};
use digsight_guidance::design::Design;
use serde::Deserialize;

use super::AppState;
use crate::pipeline::Command;

/// The active design and where its siblings are.
pub struct ActiveDesign {
    pub folder: Option<PathBuf>,
    pub file: Option<String>,
    pub drawing: serde_json::Value,
}

/// A design as the views draw it: centreline, profile, edges, tolerance.
pub fn drawing(design: &Design) -> serde_json::Value {
    serde_json::json!({
        "name": design.name,
        "tolerance": design.tolerance(),
        "station_range": design.station_range(),
        "centreline": design.centreline(),
        "profile": design.profile_samples(),
        "edges": design.edges(),
    })
}

/// The design files (`.json`, `.xml`) of a folder, by name.
fn design_files(folder: &Path) -> Vec<String> {
    let mut names: Vec<String> = std::fs::read_dir(folder)
        .into_iter()
        .flatten()
        .flatten()
        .map(|e| e.path())
        .filter(|p| p.is_file())
        .filter(|p| matches!(p.extension().and_then(|e| e.to_str()), Some("json" | "xml")))
        .filter_map(|p| p.file_name()?.to_str().map(str::to_owned))
        .collect();
    names.sort();
    names
}

pub async fn active(State(state): State<AppState>) -> impl IntoResponse {
    let active = state.design.read().expect("design lock");
    Json(serde_json::json!({ "file": active.file, "design": active.drawing }))
}

pub async fn list(State(state): State<AppState>) -> impl IntoResponse {
    let active = state.design.read().expect("design lock");
    let files = active
        .folder
        .as_deref()
        .map(design_files)
        .unwrap_or_default();
    Json(serde_json::json!({ "active": active.file, "files": files }))
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Choice {
    file: String,
}

fn refuse(code: StatusCode, message: String) -> Response {
    (code, Json(serde_json::json!({ "error": message }))).into_response()
}

pub async fn switch(State(state): State<AppState>, Json(choice): Json<Choice>) -> Response {
    let Some(folder) = state.design.read().expect("design lock").folder.clone() else {
        return refuse(StatusCode::CONFLICT, "the site has no design folder".into());
    };
    if !design_files(&folder).contains(&choice.file) {
        return refuse(
            StatusCode::NOT_FOUND,
            format!(
                "{:?} is not a design file of the design folder (see /api/designs)",
                choice.file
            ),
        );
    }
    let path = folder.join(&choice.file);
    let design = match tokio::task::spawn_blocking(move || Design::load(&path)).await {
        Ok(Ok(d)) => d,
        Ok(Err(e)) => {
            eprintln!("digsight: design switch refused: {e}");
            return refuse(
                StatusCode::UNPROCESSABLE_ENTITY,
                without_folder(&e, &folder),
            );
        }
        Err(e) => return refuse(StatusCode::INTERNAL_SERVER_ERROR, e.to_string()),
    };
    let view = drawing(&design);
    if state
        .published
        .commands
        .send(Command::SetDesign(Box::new(design)))
        .is_err()
    {
        return refuse(
            StatusCode::SERVICE_UNAVAILABLE,
            "the pipeline has stopped".into(),
        );
    }
    let mut active = state.design.write().expect("design lock");
    active.file = Some(choice.file.clone());
    active.drawing = view.clone();
    drop(active);
    Json(serde_json::json!({ "active": choice.file, "design": view })).into_response()
}

/// A loader's message with the design folder left out of its paths: a client sees the file's
/// name and the line, never where the server keeps its files (the log has the whole message).
fn without_folder(e: &impl std::fmt::Display, folder: &std::path::Path) -> String {
    let folder = folder.display().to_string();
    e.to_string()
        .replace(&format!("{folder}/"), "")
        .replace(&folder, "the design folder")
}

/// Shared, switchable.
pub type SharedDesign = Arc<std::sync::RwLock<ActiveDesign>>;
