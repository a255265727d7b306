-- The one group fit (dem::group_fit) gives alpha in both conventions: with F_s fixed by
-- the formula (`alpha`, whose `alpha_error` is now the jackknife over seeds) and with each
-- seed's measured quasi-static F0 as intercept (`alpha_qs`, `alpha_qs_error`). Rows written
-- before have NULL here until their sweep's fits are next refreshed.
ALTER TABLE fits ADD COLUMN alpha_qs REAL;
ALTER TABLE fits ADD COLUMN alpha_qs_error REAL;
