"""Human demonstrations from the browser (`teamgail play`): a local web page that records people playing a team."""
