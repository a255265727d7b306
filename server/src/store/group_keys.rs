//! `results.group_key` kept to this build's fit-group rule. The rule is the list of scene
//! fields a fit group leaves out (`dem::fields::SceneField::fit_group`): v_inf and seed,
//! and since the early stop's guard was found to vary with v_inf, that guard too. A key
//! stored under another rule would split or merge groups the fits now draw differently, so
//! when the rule stored in `store_meta` is not this build's, the start-up makes every key
//! again from its job's scene, in one transaction, and refreshes the fits of the sweeps
//! whose keys changed.

use crate::analysis::fits;
use crate::error::{ApiError, ApiResult};
use crate::store::Db;

/// The rule: the names of the fields a fit group leaves out, comma-separated.
pub fn rule() -> String {
    dem::fields::SCENE_FIELDS
        .iter()
        .filter(|f| !f.fit_group)
        .map(|f| f.name)
        .collect::<Vec<_>>()
        .join(",")
}

/// Makes the keys again when the stored rule is not [`rule`]; returns the results whose
/// key changed.
pub async fn sync(db: &Db) -> ApiResult<usize> {
    let stored: Option<(String,)> =
        sqlx::query_as("SELECT value FROM store_meta WHERE key = 'fit_group_rule'")
            .fetch_optional(&db.reader)
            .await?;
    let now = rule();
    if stored.as_ref().is_some_and(|s| s.0 == now) {
        return Ok(0);
    }
    let rows: Vec<(i64, String, String)> = sqlx::query_as(
        "SELECT r.job_id, r.group_key, j.payload FROM results r JOIN jobs j ON j.id = r.job_id",
    )
    .fetch_all(&db.reader)
    .await?;
    let changed: Vec<(i64, String)> = tokio::task::spawn_blocking(move || {
        rows.into_iter()
            .filter_map(|(id, old, payload)| {
                let scene: dem::Scene = serde_json::from_str(&payload).ok()?;
                let key = dem::fields::group_key(&scene, None);
                (key != old).then_some((id, key))
            })
            .collect()
    })
    .await
    .map_err(|e| ApiError::Internal(e.to_string()))?;
    let n = changed.len();
    let ids: Vec<i64> = changed.iter().map(|c| c.0).collect();
    db.write(move |conn| {
        let mut update =
            conn.prepare_cached("UPDATE results SET group_key = ? WHERE job_id = ?")?;
        for (id, key) in &changed {
            update.execute(rusqlite::params![key, id])?;
        }
        conn.prepare_cached(
            "INSERT INTO store_meta (key, value) VALUES ('fit_group_rule', ?)
             ON CONFLICT (key) DO UPDATE SET value = excluded.value",
        )?
        .execute([&now])?;
        Ok(Ok(()))
    })
    .await?;
    if n > 0 {
        let mut sweeps: Vec<String> = Vec::new();
        for chunk in ids.chunks(500) {
            let marks = vec!["?"; chunk.len()].join(", ");
            let sql = format!("SELECT DISTINCT sweep_id FROM sweep_jobs WHERE job_id IN ({marks})");
            let mut q = sqlx::query_as::<_, (String,)>(&sql);
            for id in chunk {
                q = q.bind(id);
            }
            sweeps.extend(q.fetch_all(&db.reader).await?.into_iter().map(|s| s.0));
        }
        sweeps.sort();
        sweeps.dedup();
        for s in &sweeps {
            fits::refresh(db, s).await?;
        }
        tracing::info!(results = n, sweeps = sweeps.len(), rule = %rule(),
                       "fit groups made again under this build's rule");
    }
    Ok(n)
}
