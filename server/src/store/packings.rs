//! The `packings` table as the packing endpoints use it: a packing's bytes, whether a sweep
//! asked for it, and its upload (on the job writer, answered after the COMMIT).

use dem::packing::PackingStats;

use crate::error::ApiError;
use crate::store::{now_ms, Db};

/// The bytes of packing `hash`: `None` when no sweep asked for it, `Some(None)` while it is
/// not prepared yet.
pub async fn data(db: &Db, hash: &str) -> Result<Option<Option<Vec<u8>>>, sqlx::Error> {
    let row: Option<(Option<Vec<u8>>,)> =
        sqlx::query_as("SELECT data FROM packings WHERE hash = ?")
            .bind(hash)
            .fetch_optional(&db.reader)
            .await?;
    Ok(row.map(|(d,)| d))
}

/// Whether a sweep asked for packing `hash`.
pub async fn known(db: &Db, hash: &str) -> Result<bool, sqlx::Error> {
    let row: Option<(i64,)> = sqlx::query_as("SELECT 1 FROM packings WHERE hash = ?")
        .bind(hash)
        .fetch_optional(&db.reader)
        .await?;
    Ok(row.is_some())
}

/// Stores the bytes of packing `hash` with its grain count and statistics, unless it has
/// them already (the first upload wins).
pub async fn store(
    db: &Db,
    hash: String,
    bytes: Vec<u8>,
    grains: i64,
    stats: PackingStats,
) -> Result<(), ApiError> {
    db.write(move |conn| {
        conn.prepare_cached(
            "UPDATE packings SET data = ?, bytes = ?, grains = ?, packing_fraction = ?,
                    bulk_density = ?, ready_ms = ?
             WHERE hash = ? AND data IS NULL",
        )?
        .execute(rusqlite::params![
            bytes.as_slice(),
            bytes.len() as i64,
            grains,
            stats.packing_fraction,
            stats.bulk_density,
            now_ms(),
            &hash
        ])?;
        Ok(Ok(()))
    })
    .await
}
