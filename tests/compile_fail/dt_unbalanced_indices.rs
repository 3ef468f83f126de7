gr::constraint! {
    pub struct Kern;
    fields { phi, v^i }
    dt v^i = d_k v^k;
}

fn main() {}
