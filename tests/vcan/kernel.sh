# Sourced by tests/vcan/run and tests/package/run: Debian's kernel package
# for the test VMs, downloaded once (cached in $cache) and unpacked with its
# modules' dependency files. Sets kver (e.g. 6.1.0-28-amd64) and kdir (the
# unpacked package: $kdir/boot/vmlinuz-$kver, $kdir/lib/modules/$kver).
# Needs: cache, log (a function); kmod on the host (depmod).
felbrake_kernel() {
    local abi dl
    mkdir -p "$cache"
    abi=$(apt-cache depends linux-image-amd64 2>/dev/null | awk '/Depends: linux-image-/ {print $2; exit}')
    if [[ -z $abi ]]; then
        apt-get update -qq
        abi=$(apt-cache depends linux-image-amd64 | awk '/Depends: linux-image-/ {print $2; exit}')
    fi
    kver=${abi#linux-image-}
    kdir=$cache/$abi
    if [[ ! -e $kdir/boot/vmlinuz-$kver ]]; then
        log "downloading $abi (once; cached in $cache)"
        # apt fetches as user _apt: into a directory it may write.
        dl=$(mktemp -d)
        chmod 0777 "$dl"
        (cd "$dl" && apt-get download -qq "$abi")
        rm -f "$cache/$abi"_*.deb
        mv "$dl/$abi"_*.deb "$cache/"
        rm -rf "$dl"
        rm -rf "$kdir.tmp"
        dpkg -x "$cache/$abi"_*.deb "$kdir.tmp"
        depmod -b "$kdir.tmp" "$kver"
        mv "$kdir.tmp" "$kdir"
    fi
}
